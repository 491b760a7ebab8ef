"""Every user-facing failure, through the command line: non-zero exit, the message, no traceback.

The table of the docs' Reliability page (``docs/components/reliability.md``) lists these cases.
Each case is its own process running the real entry point (``sdqn-train``, ``sdqn-convert``, ...)
with ``sys.argv`` set, so the exit status and stderr are what a user sees. To keep ~25 processes
affordable (a fresh interpreter spends 3-6 s importing torch), one helper process imports
everything once and ``fork()``s a child per case (two at a time); one case also runs as a plain
``python -m`` subprocess to show the two agree. The helper first makes a tiny training run and its
trajectory dataset for the cases that need them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TINY = [
    "env.num_envs=4",
    "env.num_actions=4",
    "algo.total_frames=64",
    "algo.frames_per_batch=64",
    "algo.init_random_frames=64",
    "algo.batch_size=16",
    "algo.buffer_size=500",
    "eval.jobs=1",
    "eval.max_steps=20",
    "checkpoint_every_frames=64",
    "progress=false",
    "logger=none",
    "threads=1",
]
#: the stages read the tiny run with these (its dataset was collected with 64 states)
STAGE = [
    "env.num_actions=4",
    "collect.num_states=64",
    "convert.sweep_scales=[1.0]",
    "convert.sweep_timesteps=[1]",
    "convert.sweep_states=8",
    "convert.sweep_timesteps_states=8",
    "progress=false",
    "threads=1",
]

# (id, app, arguments, exit status, message regex). {run}: the tiny run; {tmp}: a scratch dir.
CASES = [
    ("misspelt_key", "train", ["collision.lmit=3"], 1, r"Key 'lmit' not in 'CollisionConfig'"),
    ("wrong_type", "train", ["env.num_agvs=many"], 1, r"'many'.*could not be converted to Int"),
    ("unknown_preset", "train", ["experiment=nope"], 1, r"Could not find 'experiment/nope'"),
    ("unknown_layout", "train", ["env.layout=papr"], 2, r"unknown layout 'papr'"),
    (
        "bad_layout_char",
        "train",
        ["env.layout={tmp}/bad_char.txt"],
        2,
        r"unknown character 'X' at row 1, column 2",
    ),
    (
        "layout_not_rectangular",
        "train",
        ["env.layout={tmp}/ragged.txt"],
        2,
        r"not rectangular: row 1 has 3 cells",
    ),
    (
        "layout_without_station",
        "train",
        ["env.layout={tmp}/no_station.txt"],
        2,
        r"has no picking station \('S'\)",
    ),
    (
        "layout_unfinishable_with_random_stations",
        "train",
        ["env.layout={tmp}/split.txt", "env.num_agvs=1"],
        2,
        r"pod spot \(1, 1\) has no loaded route to picking station \(2, 5\).*"
        r"station_assignment=nearest",
    ),
    ("too_many_agvs", "train", ["env.num_agvs=99"], 2, r"8 AGV start cells.*99 AGVs"),
    ("zero_agvs", "train", ["env.num_agvs=0"], 2, r"num_agvs must be"),
    (
        "batch_not_multiple_of_envs",
        "train",
        ["env.num_envs=3"],
        2,
        r"frames_per_batch \(\d+\) must be a multiple of env.num_envs \(3\)",
    ),
    (
        "unknown_algorithm",
        "train",
        ["algo.name=sac"],
        1,
        r"Invalid value 'sac', expected one of \[ddqn, dueling_dqn\]",
    ),
    (
        "key_of_another_algorithm",
        "train",
        ["algo=ppo", "algo.margin=0.5"],
        1,
        r"Key 'margin' not in 'PPOConfig'\s+full_key: algo.margin",
    ),
    (
        "guided_without_its_schema",
        "train",
        [*TINY, "algo.guided=true"],
        2,
        r"algo.guided=true needs the guided keys: use algo=ddqn_guided \(not algo=ddqn\)",
    ),
    ("resume_missing", "train", [*TINY, "resume={tmp}/nowhere"], 2, r"resume=.* does not exist"),
    (
        "fresh_start_in_a_used_run_directory",
        "train",
        [*TINY, "hydra.run.dir={tmp}/used_run"],
        2,
        r"already holds checkpoints of an earlier run \(checkpoint-\d+\): continue it with resume=",
    ),
    (
        "resume_other_architecture",
        "train",
        [*TINY, "encoder.pod_map=true", "resume={run}"],
        2,
        r"holds a different network \(in_channels: checkpoint has 5, this run has 6",
    ),
    (
        "resume_corrupt_checkpoint",
        "train",
        [*TINY, "resume={tmp}/corrupt_run"],
        2,
        r"no complete checkpoint under .*truncated or rewritten",
    ),
    ("missing_source", "convert", STAGE, 2, r"source=<run directory> is required"),
    ("source_not_a_directory", "convert", [*STAGE, "source={tmp}/nowhere"], 2, r"not a directory"),
    (
        "source_without_policy",
        "convert",
        [*STAGE, "source={tmp}/empty_run"],
        2,
        r"policy.pt' does not exist: run the stage that writes it first",
    ),
    (
        "source_checkpoint_missing",
        "convert",
        [*STAGE, "source_checkpoint=best", "source={tmp}/unfinished_dataset_run"],
        2,
        r"source_checkpoint=best reads .*policy_best\.pt', which does not exist",
    ),
    (
        "override_conflicts_with_the_run",
        "convert",
        [*STAGE, "encoder.pod_map=true", "source={run}"],
        2,
        r"encoder.pod_map=true conflicts with the run in .*trained with encoder.pod_map=false "
        r"\(config.json\).*Drop the override \(encoder.pod_map\)",
    ),
    (
        # a directory without config.json: the weights' own architecture check
        "policy_other_architecture",
        "convert",
        [*STAGE, "encoder.pod_map=true", "source={tmp}/unfinished_dataset_run"],
        2,
        r"policy.pt. holds a different network: in_channels: file 5 vs network 6",
    ),
    (
        "dataset_other_settings",
        "convert",
        [*STAGE, "collect.num_states=32", "source={run}"],
        2,
        r"collected with other settings \(num_states: dataset 64 vs config 32\)",
    ),
    (
        "dataset_unfinished",
        "convert",
        [*STAGE, "source={tmp}/unfinished_dataset_run"],
        2,
        r"has no dataset.json: its collection did not finish",
    ),
    (
        "first_layer_scale_not_positive",
        "convert",
        [*STAGE, "convert.first_layer_scale=0", "source={run}"],
        2,
        r"first_layer_scale must be",
    ),
    (
        "timesteps_not_positive",
        "convert",
        [*STAGE, "convert.timesteps=0", "source={run}"],
        2,
        r"timesteps must be",
    ),
    (
        "unknown_spike_mode",
        "convert",
        [*STAGE, "convert.spike_mode=triple", "source={run}"],
        2,
        r"Unknown spike_mode 'triple'",
    ),
    (
        "unknown_eval_policy",
        "eval",
        [*STAGE, "policy=gpt", "source={run}"],
        2,
        r"policy must be 'ann', 'student' or 'snn'",
    ),
    (
        "unknown_planner",
        "rollout",
        ["policy=planner", "planner=astar", "progress=false"],
        2,
        r"planner must be one of",
    ),
    (
        "samna_placeholder",
        "export",
        [*STAGE, "export.deploy=true", "source={run}"],
        2,
        r"samna",
    ),
]

_APPS = {
    "train": ("sdqn-train", "sdqn_torchrl.apps.train", "main"),
    "convert": ("sdqn-convert", "sdqn_torchrl.apps.stages", "convert_main"),
    "eval": ("sdqn-eval", "sdqn_torchrl.apps.stages", "evaluate_main"),
    "export": ("sdqn-export", "sdqn_torchrl.apps.stages", "export_main"),
    "rollout": ("sdqn-rollout", "sdqn_torchrl.apps.rollout", "main"),
}


# ---------------------------------------------------------------- the helper process


def _prepare(work: Path) -> None:
    """Scratch files of the cases: layout files, a damaged run, an empty run."""
    (work / "bad_char.txt").write_text("@..S\n.PX.\n....\n")
    (work / "ragged.txt").write_text("@..S\n.P.\n....\n")
    (work / "no_station.txt").write_text("@...\n.PP.\n....\n")
    # column 3 fences loaded AGVs: pod (1, 1) reaches station (2, 0) only
    (work / "split.txt").write_text("@..P..\n.P.P.P\nS..P.S\n")
    (work / "empty_run").mkdir()
    run = work / "run"
    corrupt = work / "corrupt_run"
    shutil.copytree(run / "checkpoints", work / "used_run" / "checkpoints")
    shutil.copytree(run / "checkpoints", corrupt / "checkpoints")
    for ckpt in (corrupt / "checkpoints").iterdir():
        victim = max(
            (p for p in (ckpt / "components").rglob("*") if p.is_file()),
            key=lambda p: p.stat().st_size,
        )
        victim.write_bytes(victim.read_bytes()[:64])
    unfinished = work / "unfinished_dataset_run"
    unfinished.mkdir()
    shutil.copy(run / "policy.pt", unfinished / "policy.pt")
    shutil.copytree(run / "trajectories" / "states", unfinished / "trajectories" / "states")


def _child(app: str, args: list[str], work: Path, name: str) -> None:
    """In the forked child: run the entry point like a console script, then ``_exit``."""
    prog, module, func = _APPS[app]
    err = os.open(work / f"{name}.stderr", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    out = os.open(work / f"{name}.stdout", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(err, 2)
    os.dup2(out, 1)
    code = 0
    try:
        import importlib

        entry = getattr(importlib.import_module(module), func)
        if not any(a.startswith("hydra.run.dir=") for a in args):
            args = [*args, f"hydra.run.dir={work}/hydra/{name}"]
        sys.argv = [prog, *args]
        entry()
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except BaseException:  # what an uncaught exception does in a console script
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _fork(app: str, args: list[str], work: Path, name: str) -> int:
    pid = os.fork()
    if pid == 0:
        _child(app, args, work, name)
    return pid


def _status(wait_status: int) -> int:
    return os.waitstatus_to_exitcode(wait_status)


def helper(work: Path, jobs: int = 2) -> dict:
    import torch

    torch.set_num_threads(1)
    import sdqn_torchrl.apps.rollout  # noqa: F401  (import once, before forking)
    import sdqn_torchrl.apps.stages  # noqa: F401
    import sdqn_torchrl.apps.train  # noqa: F401
    import sdqn_torchrl.pipeline  # noqa: F401
    import sdqn_torchrl.training.stages  # noqa: F401

    os.chdir(work)
    _, status = os.waitpid(
        _fork("train", [*TINY, f"hydra.run.dir={work}/run"], work, "setup_run"), 0
    )
    if _status(status) != 0:
        return {"setup": (work / "setup_run.stderr").read_text()[-3000:]}
    pid = os.fork()
    if pid == 0:  # the tiny run's dataset (what sdqn-pipeline's collect stage writes)
        try:
            from hydra import compose, initialize_config_dir

            from sdqn_torchrl.apps._hydra import CONFIG_PATH
            from sdqn_torchrl.training.stages import stage_collect

            with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
                cfg = compose(config_name="config", overrides=STAGE)
            stage_collect(cfg, work / "run")
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    _prepare(work)
    results, running = {}, {}
    pending = list(CASES)
    while pending or running:
        while pending and len(running) < jobs:
            name, app, args, _, _ = pending.pop(0)
            args = [a.format(run=work / "run", tmp=work) for a in args]
            running[_fork(app, args, work, name)] = name
        pid, status = os.wait()
        name = running.pop(pid)
        results[name] = {
            "exit": _status(status),
            "stderr": (work / f"{name}.stderr").read_text(),
        }
    return results


# ---------------------------------------------------------------- the tests


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    if not hasattr(os, "fork"):
        pytest.skip("the helper forks (POSIX only)")
    work = tmp_path_factory.mktemp("cli")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    done = subprocess.run(
        [sys.executable, __file__, str(work)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((work / "results.json").read_text())
    assert "setup" not in results, results.get("setup")
    return results


@pytest.mark.parametrize(
    ("name", "status", "pattern"), [(c[0], c[3], c[4]) for c in CASES], ids=[c[0] for c in CASES]
)
def test_user_error(outcomes, name, status, pattern):
    result = outcomes[name]
    stderr = result["stderr"]
    assert result["exit"] == status, stderr[-2000:]
    assert re.search(pattern, stderr, re.S), stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    if status == 2:
        errors = [line for line in stderr.splitlines() if ": error: " in line]
        assert len(errors) == 1 and re.search(pattern, errors[0]), stderr[-2000:]


def test_a_plain_subprocess_agrees_with_the_forked_helper(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    done = subprocess.run(
        [sys.executable, "-m", "sdqn_torchrl.apps.train", "env.num_envs=3"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2
    assert done.stderr.startswith("sdqn-train: error: algo.frames_per_batch"), done.stderr
    assert "Traceback" not in done.stderr


def test_a_bug_keeps_its_traceback():
    from sdqn_torchrl.apps._hydra import is_user_error

    try:
        {}["missing"]  # a bug: Python raised it, not a validation
    except KeyError as err:
        assert not is_user_error(err)
    from sdqn_torchrl.envs import LayoutError, WarehouseLayout

    with pytest.raises(LayoutError) as info:
        WarehouseLayout.from_ascii("@.X")
    assert is_user_error(info.value)


if __name__ == "__main__":
    work = Path(sys.argv[1])
    (work / "results.json").write_text(json.dumps(helper(work)))
