"""``kill -9`` of ``sdqn-train`` (between checkpoints and in the middle of writing one), resume.

The run must continue from the last *complete* checkpoint and end with the same evaluation
schedule as an uninterrupted run: ``eval.csv`` and the csv logger's scalars have no duplicated
and no missing rows. A damaged
checkpoint is reported and skipped; loading never changes a checkpoint's bytes.

``benchmarks/kill_loop.py`` runs :func:`kill_and_resume` many times in a row (random kill times).
"""

from __future__ import annotations

import csv
import os
import random
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from sdqn_torchrl.training.checkpointing import FAULT_ENV

#: a DQN run of a few seconds: 8 batches, an evaluation and a checkpoint every 2 batches
DQN = [
    "env.num_envs=4",
    "env.num_actions=4",
    "algo.total_frames=512",
    "algo.frames_per_batch=64",
    "algo.init_random_frames=64",
    "algo.batch_size=16",
    "algo.buffer_size=500",
    "eval.jobs=1",
    "eval.max_steps=20",
    "eval.every_frames=128",
    "checkpoint_every_frames=128",
    "progress=false",
    # the csv logger appends: a resume must not log the rows after its checkpoint twice
    "logger=csv",
    "logger.log_every_frames=128",
    "threads=1",
]
#: behaviour cloning (guided): 6 rounds of 64 frames, an evaluation and a checkpoint every 2
BC = [
    "algo=ddqn_guided",
    *[a for a in DQN if not a.startswith("algo.total_frames")],
    "algo.total_frames=384",
    "algo.demo_frames=64",
    "algo.bc_updates=60",
    "algo.bc_updates_per_round=10",
    "algo.bc_batch_size=16",
]
SCENARIOS = {"dqn": DQN, "bc": BC}


def _cmd(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "sdqn_torchrl.apps.train", *args]


def _env(**extra: str) -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", **extra}
    env.pop(FAULT_ENV, None) if FAULT_ENV not in extra else None
    return env


def _run(args: list[str], cwd: Path, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        _cmd(args), cwd=cwd, env=_env(**extra), capture_output=True, text=True, timeout=600
    )


def eval_frames(run_dir: Path) -> list[int]:
    with (run_dir / "eval.csv").open() as f:
        return [int(row["frames"]) for row in csv.DictReader(f)]


def logged_steps(run_dir: Path) -> dict[str, list[int]]:
    """The steps of every scalar the csv logger wrote, per file."""
    return {
        str(p.relative_to(run_dir / "logs")): [
            int(line.split(",")[0]) for line in p.read_text().split()
        ]
        for p in sorted((run_dir / "logs").rglob("*.csv"))
    }


def reference_frames(scenario: str, workdir: Path) -> list[int]:
    """The evaluation schedule of an uninterrupted run (run once per ``workdir``)."""
    workdir.mkdir(parents=True, exist_ok=True)
    if (workdir / "reference" / "summary.json").is_file():
        return eval_frames(workdir / "reference")
    out = _run([*SCENARIOS[scenario], f"hydra.run.dir={workdir}/reference"], workdir)
    assert out.returncode == 0, out.stderr[-3000:]
    return eval_frames(workdir / "reference")


def kill_and_resume(
    scenario: str, workdir: Path, expected: list[int], kill_in_save: int | None, delay: float = 0
) -> str:
    """Start a run, SIGKILL it (inside save number ``kill_in_save``, or after ``delay`` seconds),
    resume it, and check the result against ``expected``. Returns how the first run ended."""
    # a fresh directory per call: a reused one would hold an earlier run's (newer) checkpoints
    run_dir = workdir / f"run-{scenario}-{kill_in_save}-{delay:.2f}-{uuid.uuid4().hex[:8]}"
    args = [*SCENARIOS[scenario], f"hydra.run.dir={run_dir}"]
    if kill_in_save is not None:
        first = _run(args, workdir, **{FAULT_ENV: str(kill_in_save)})
        assert first.returncode == -signal.SIGKILL, first.stderr[-3000:]
        # the killed save left no visible checkpoint of its step
        how = f"killed inside checkpoint save {kill_in_save}"
    else:
        proc = subprocess.Popen(
            _cmd(args),
            cwd=workdir,
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        code = proc.wait(timeout=60)
        how = "finished before the kill" if code == 0 else f"killed after {delay:.1f} s"
    if not (run_dir / "checkpoints").is_dir() or not any(
        p.name.startswith("checkpoint-") for p in (run_dir / "checkpoints").iterdir()
    ):
        how += " (before its first checkpoint: fresh start)"
        resume = _run(args, workdir)
    else:
        resume = _run([*args, f"resume={run_dir}"], workdir)
    assert resume.returncode == 0, f"{how}: {resume.stderr[-3000:]}"
    assert "Traceback" not in resume.stderr, resume.stderr[-3000:]
    frames = eval_frames(run_dir)
    assert len(frames) == len(set(frames)), f"{how}: duplicated eval rows {frames}"
    assert frames == expected, f"{how}: eval rows {frames}, uninterrupted run {expected}"
    logged, reference = logged_steps(run_dir), logged_steps(workdir / "reference")
    assert logged == reference, f"{how}: logged steps {logged}, uninterrupted run {reference}"
    assert (run_dir / "learning_curve.png").stat().st_size > 0
    assert (run_dir / "policy.pt").is_file() and (run_dir / "summary.json").is_file()
    leftovers = [p.name for p in (run_dir / "checkpoints").iterdir() if p.name.startswith(".")]
    assert not leftovers, f"{how}: temporaries left behind {leftovers}"
    return how


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("kill")


@pytest.mark.parametrize("scenario", ["dqn", "bc"])
def test_kill_inside_checkpoint_save_then_resume(scenario, workdir):
    expected = reference_frames(scenario, workdir / scenario)
    assert len(expected) >= 3
    # save 2 is a scheduled one in the middle of the run
    kill_and_resume(scenario, workdir / scenario, expected, kill_in_save=2)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["dqn", "bc"])
def test_kill_at_a_random_moment_then_resume(scenario, workdir):
    expected = reference_frames(scenario, workdir / scenario)
    rng = random.Random(0)
    for _ in range(2):
        kill_and_resume(
            scenario, workdir / scenario, expected, kill_in_save=None, delay=rng.uniform(6, 14)
        )
