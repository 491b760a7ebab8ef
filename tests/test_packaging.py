"""The built wheel works outside the source tree: configs shipped, apps run from any directory.

Builds the wheel from a copy of the tracked package files (``pip wheel --no-deps
--no-build-isolation``, offline), installs it with ``--no-deps`` into a fresh venv that sees the
dependencies of the running interpreter through a ``.pth`` line (not the source tree: the
editable-install hook of a development venv is not run from there), and runs the console
scripts from an unrelated directory.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

import sdqn_torchrl

SOURCE = Path(sdqn_torchrl.__file__).resolve().parents[1]


def _offline_wheel_build() -> bool:
    """An offline build (no isolation) needs setuptools >= 70.1 (bdist_wheel built in) or wheel."""
    try:
        import setuptools
    except ImportError:
        return False
    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    if (major, minor) >= (70, 1):
        return True
    import importlib.util

    return importlib.util.find_spec("wheel") is not None


pytestmark = [
    pytest.mark.skipif(
        not (SOURCE / "pyproject.toml").is_file(), reason="needs the source tree (pyproject.toml)"
    ),
    pytest.mark.skipif(
        not _offline_wheel_build(),
        reason='an offline wheel build needs setuptools>=70.1 or wheel (pip install -e ".[dev]")',
    ),
]

USER_EXPERIMENT = """\
# @package _global_
experiment: my_warehouse
env:
  layout: ${hydra:runtime.cwd}/tiny.txt
  num_agvs: 2
collision:
  limit: 7
"""


def _run(args: list[str], cwd: Path, env: dict, timeout: int = 300) -> str:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{args} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(venv bin dir, environment, working directory)`` of a wheel installed in a fresh venv."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"  # only what the wheel is built from: no stray build/ in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(SOURCE / name, src / name)
    shutil.copytree(
        SOURCE / "sdqn_torchrl",
        src / "sdqn_torchrl",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env |= {"PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1", "OMP_NUM_THREADS": "1"}
    dist = root / "dist"
    _run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation"]
        + ["-q", "-w", str(dist)],
        cwd=root,
        env=env,
    )
    (wheel,) = dist.glob("sdqn_torchrl-*.whl")
    target = root / "venv"
    venv.EnvBuilder(with_pip=False).create(target)
    bindir = target / ("Scripts" if os.name == "nt" else "bin")
    python = bindir / ("python.exe" if os.name == "nt" else "python")
    site = Path(
        subprocess.check_output(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            text=True,
        ).strip()
    )
    # the dependencies (torch, torchrl, hydra, ...) of this interpreter, appended after the
    # venv's own site-packages, so the installed wheel wins over any development install
    (site / "_shared_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q"]
        + [str(wheel)],
        cwd=root,
        env=env,
    )
    work = root / "elsewhere"
    work.mkdir()
    (work / "tiny.txt").write_text("@.@.\n.PP.\n...S\n")
    user = work / "my_conf" / "experiment"
    user.mkdir(parents=True)
    (user / "my_warehouse.yaml").write_text(USER_EXPERIMENT)
    return bindir, env, work


def test_the_installed_package_is_the_wheel(installed):
    bindir, env, work = installed
    out = _run(
        [
            str(bindir / "python"),
            "-c",
            "import sdqn_torchrl.apps._hydra as h; print(h.CONFIG_PATH)",
        ],
        cwd=work,
        env=env,
    )
    config_dir = Path(out.strip())
    assert str(SOURCE) not in str(config_dir) and config_dir.is_relative_to(bindir.parent)
    assert (config_dir / "config.yaml").is_file()
    assert (config_dir / "experiment" / "quickstart.yaml").is_file()


def test_train_cfg_job_runs_from_another_directory(installed):
    bindir, env, work = installed
    out = _run([str(bindir / "sdqn-train"), "experiment=quickstart", "--cfg", "job"], work, env)
    assert "experiment: quickstart" in out and "guided: true" in out


def test_a_user_config_folder_adds_experiments_and_layouts(installed):
    bindir, env, work = installed
    out = _run(
        [str(bindir / "sdqn-train"), f"hydra.searchpath=[file://{work / 'my_conf'}]"]
        + ["experiment=my_warehouse", "--cfg", "job", "--resolve"],
        work,
        env,
    )
    assert "experiment: my_warehouse" in out and "limit: 7" in out
    assert f"layout: {work / 'tiny.txt'}" in out


def test_a_one_step_rollout_runs_from_another_directory(installed):
    bindir, env, work = installed
    out = _run(
        [str(bindir / "sdqn-rollout"), "rollout.steps=1", "rollout.out=anim/one", "threads=1"],
        work,
        env,
    )
    assert '"steps": 1' in out
    assert (work / "anim" / "one.gif").stat().st_size > 0
    assert (work / "anim" / "one.png").stat().st_size > 0
