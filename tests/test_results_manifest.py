"""Every committed result file is written by a committed command, at the path that command writes.

Walks the repository's ``results/`` (the convention: :mod:`sdqn_torchrl.provenance`; each results
folder's ``MANIFEST.yaml`` lists its files with their commands, ``ARCHIVE.json`` records files
copied in by ``sdqn-archive``) and the documents that cite result files (the README, the pages of
the documentation site under ``docs/``, every ``README.md`` / hand-written ``docs:`` entry under
``results/``): every path they cite exists.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from sdqn_torchrl.provenance import MANIFEST_NAME, check_doc_links, check_results

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
DOCS = ROOT / "docs"

pytestmark = pytest.mark.skipif(not RESULTS.is_dir(), reason="needs the source tree's results/")


def test_every_result_file_has_its_command():
    problems = check_results(RESULTS, ROOT)
    assert not problems, "results/ provenance:\n" + "\n".join(problems)


def _site_pages() -> list[Path]:
    """The documentation site's Markdown pages (not its build output)."""
    build = DOCS / "_build"
    return sorted(p for p in DOCS.rglob("*.md") if build not in p.parents)


def _docs() -> list[Path]:
    docs = [ROOT / "README.md", *_site_pages(), *RESULTS.rglob("README.md")]
    for manifest in RESULTS.rglob(MANIFEST_NAME):
        data = yaml.safe_load(manifest.read_text()) or {}
        docs += [manifest.parent / d for d in data.get("docs", []) or []]
    return sorted({d for d in docs if d.is_file()})


_MISSING = re.compile(r"(?P<doc>.+): cites (?P<path>results/\S+), which does not exist$")


def _docs_page_link(problem: str) -> bool:
    """A link to a page of the site's results section (``docs/results/<page>.md``, written
    ``docs/results/...`` in the README or ``../results/...`` from another page) also reads as
    ``results/<page>.md``; it is a page, not a result file (the link itself is checked)."""
    found = _MISSING.match(problem)
    if found is None or not (DOCS / found["path"]).is_file():
        return False
    text = Path(found["doc"]).read_text()
    return any(f"]({prefix}{found['path']}" in text for prefix in ("docs/", "../"))


def test_documents_cite_only_files_that_exist():
    problems = [p for p in check_doc_links(_docs(), ROOT) if not _docs_page_link(p)]
    assert not problems, "\n".join(problems)


def test_docs_pages_are_checked_too():
    # the site's pages quote results and show their figures: the check above covers them
    pages = _site_pages()
    assert DOCS / "index.md" in pages and DOCS / "results" / "learned_fleets.md" in pages
    assert set(pages) <= set(_docs())
