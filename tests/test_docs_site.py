"""The documentation site renders in a real browser: headless Chromium over the built HTML.

Build the site first, as ``.ci/run`` does::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Then the front page must show its title and heading, the API page of ``sdqn_torchrl.envs`` the
documented ``RMFSEnv``, and every ``<img>`` of every page that has one must have loaded
(``naturalWidth > 0``). Without the built site, selenium, Chromium or chromedriver the tests skip
and say which is missing; with ``SDQN_REQUIRE_DOCS=1`` (``.ci/run`` sets it) that is a failure.
Chromium and chromedriver are Debian's (``apt-get install chromium chromium-driver``).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.docs

ROOT = Path(__file__).resolve().parents[1]
SITE = Path(os.environ.get("SDQN_DOCS_SITE", ROOT / "docs" / "_build" / "html"))
BUILD = "python -m sphinx -W --keep-going -b html docs docs/_build/html"
API_PAGE = "api/generated/sdqn_torchrl.envs.html"

# Chromium's flags: headless, no sandbox (root in CI), and nothing that phones home (the closed
# network refuses those connections, and Chromium would wait on them).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--window-size=1280,1024",
)


def _unavailable(reason: str) -> None:
    if os.environ.get("SDQN_REQUIRE_DOCS") == "1":
        pytest.fail(f"{reason} (SDQN_REQUIRE_DOCS=1: the docs site must be built and tested)")
    pytest.skip(reason)


def _executable(*names: str) -> str | None:
    for name in names:
        found = shutil.which(name) or shutil.which(name, path="/usr/bin")  # Debian's packages
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not (SITE / "index.html").is_file():
        _unavailable(f"no built docs site at {SITE}: build it with `{BUILD}`")
    if not (SITE / API_PAGE).is_file():
        _unavailable(f"the built site at {SITE} has no {API_PAGE}: rebuild it with `{BUILD}`")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _unavailable('selenium is not installed: pip install -e ".[docs]"')
    chromium = _executable("chromium", "chromium-browser")
    driver_path = _executable("chromedriver")
    if chromium is None or driver_path is None:
        _unavailable("no chromium / chromedriver: apt-get install chromium chromium-driver")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SE_OFFLINE", "true")  # Selenium Manager: never download a driver or browser
        driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def _open(driver, page: str) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get((SITE / page).as_uri())
    WebDriverWait(driver, 30).until(
        lambda d: d.execute_script("return document.readyState") == "complete"
    )


def _images(driver) -> list[tuple[str, bool, int]]:
    """``(src, complete, naturalWidth)`` of every ``<img>`` on the page."""
    return [
        (src, complete, width)
        for src, complete, width in driver.execute_script(
            "return Array.from(document.images)"
            ".map(i => [i.getAttribute('src'), i.complete, i.naturalWidth]);"
        )
    ]


def _broken(images: list[tuple[str, bool, int]]) -> list[str]:
    return [src for src, complete, width in images if not complete or width <= 0]


def test_front_page_renders_with_its_figure(browser):
    from selenium.webdriver.common.by import By

    _open(browser, "index.html")
    assert browser.title.startswith("sdqn-torchrl"), browser.title
    assert browser.find_element(By.TAG_NAME, "h1").text.startswith("sdqn-torchrl")
    images = _images(browser)
    assert any("snn_1agv" in src for src, _, _ in images), images  # the README's picture
    assert not _broken(images), f"broken images on the front page: {_broken(images)}"
    # the navigation reaches the components, the results and the API reference (one script
    # call: a WebDriver round trip per link is slow on a loaded machine)
    links = browser.execute_script("return Array.from(document.links).map(a => a.href);")
    for target in ("getting_started.html", "results/learned_fleets.html", "api/index.html"):
        assert any(href.endswith(target) for href in links), target


def test_api_page_shows_a_documented_class(browser):
    from selenium.webdriver.common.by import By

    _open(browser, API_PAGE)
    assert browser.find_element(By.TAG_NAME, "h1").text.startswith("sdqn_torchrl.envs")
    entry = browser.find_element(By.ID, "sdqn_torchrl.envs.RMFSEnv")  # the class's anchor
    assert entry.is_displayed() and "RMFSEnv" in entry.text
    # its docstring, rendered beside the signature (textContent: no layout of the long page)
    doc = browser.execute_script(
        "return document.getElementById('sdqn_torchrl.envs.RMFSEnv')"
        ".closest('dl').querySelector('dd').textContent;"
    )
    assert "A robotic mobile fulfillment system" in doc, doc[:300]
    assert browser.find_element(By.ID, "sdqn_torchrl.envs.WarehouseLayout").is_displayed()
    assert not _broken(_images(browser))


def test_every_figure_of_the_site_loads(browser):
    pages = sorted(
        p.relative_to(SITE).as_posix()
        for p in SITE.rglob("*.html")
        if "<img" in p.read_text(errors="replace")
    )
    assert "index.html" in pages and any(p.startswith("results/") for p in pages), pages
    broken = {}
    for page in pages:
        _open(browser, page)
        images = _images(browser)
        assert images, f"{page}: its HTML has an <img> but the browser shows none"
        if _broken(images):
            broken[page] = _broken(images)
    assert not broken, f"images that did not load: {broken}"
