"""Resuming a training run: refuse another network or another experiment, restore the rest.

:func:`start_run_checkpointer` is what a trainer calls: it resolves ``cfg.resume`` (the newest
checkpoint that verifies, :func:`~sdqn_torchrl.training.checkpointing.resolve_resume`), refuses a
checkpoint of another architecture (:func:`check_architecture`) or of another configuration
(:func:`check_resume_config`: every section of :data:`RESUME_CHECKED` but the keys of
:data:`RESUME_FREE`), and restores every component.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torchrl.checkpoint import Checkpoint

from sdqn_torchrl._io import atomic_write_json
from sdqn_torchrl.training.checkpointing import (
    CheckpointMismatchError,
    FinalStateRunCheckpointer,
    _clean_partial_saves,
    _rotated,
    resolve_resume,
)

__all__ = [
    "RESUME_CHECKED",
    "RESUME_FREE",
    "check_architecture",
    "check_resume_config",
    "start_run_checkpointer",
]


def check_architecture(path: str | Path, expected: dict) -> None:
    """Raise :class:`CheckpointMismatchError` if the saved network differs from ``expected``."""
    saved: dict = {}
    try:
        Checkpoint(architecture=saved).load(path, components={"architecture"})
    except Exception as err:
        raise CheckpointMismatchError(
            f"checkpoint {str(path)!r} is corrupt or not an sdqn-torchrl training checkpoint "
            f"(could not read its 'architecture' component: {err})"
        ) from err
    diffs = [
        f"{key}: checkpoint has {saved.get(key)!r}, this run has {value!r}"
        for key, value in expected.items()
        if saved.get(key) != value
    ]
    if diffs:
        raise CheckpointMismatchError(
            f"checkpoint {str(path)!r} holds a different network ({'; '.join(diffs)}). Resume "
            f"with the configuration it was trained with (see config.json in its run directory)."
        )


#: config sections that define what a run learns (and on which validation jobs eval.csv is
#: measured): a resume that changes one of them would silently continue another experiment
RESUME_CHECKED = (
    "env",
    "collision",
    "stall",
    "shaping",
    "encoder",
    "model",
    "algo",
    "eval",
    "seed",
)
#: keys of those sections a resume may change: how long to train and when/what else to evaluate
RESUME_FREE = (
    "algo.total_frames",
    "eval.every_frames",
    "eval.test_jobs",
    "eval.test_seed",
    "eval.shields",
    "eval.output_suffix",
)


def _flatten(config: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(config, dict):
        return {prefix: config}
    flat: dict[str, Any] = {}
    for key, value in config.items():
        flat.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return flat


def check_resume_config(path: str | Path, config: dict, allow: list[str] | tuple = ()) -> None:
    """Raise :class:`CheckpointMismatchError` if a resume changes what the run learns.

    Compares the configuration saved in the checkpoint at ``path`` with this run's ``config``
    on the sections of :data:`RESUME_CHECKED` (the environment, collision limit, reward,
    network, algorithm, validation jobs and seed), except the keys of :data:`RESUME_FREE`
    (``algo.total_frames`` above all: extending a run is what a resume is for) and the dotted
    keys or section prefixes in ``allow`` (``resume_allow=[algo.lr]``). A key only one side
    knows (a run resumed by a newer version) is not compared; nor is anything for a
    checkpoint that saved no configuration.

    >>> import tempfile
    >>> from pathlib import Path
    >>> from sdqn_torchrl.training.checkpointing import VerifiedCheckpoint
    >>> d = Path(tempfile.mkdtemp()) / "checkpoint-000000000001"
    >>> saved = {"collision": {"limit": 1}, "algo": {"total_frames": 100}}
    >>> _ = VerifiedCheckpoint(config=saved).save(d)
    >>> check_resume_config(d, {"collision": {"limit": 1}, "algo": {"total_frames": 900}})
    >>> check_resume_config(d, {"collision": {"limit": 40}, "algo": {"total_frames": 900}})
    Traceback (most recent call last):
    ...
    sdqn_torchrl.training.checkpointing.CheckpointMismatchError: ...collision.limit: the run has 1, this resume 40...
    """
    saved: dict = {}
    try:
        Checkpoint(config=saved).load(path, components={"config"})
    except Exception:  # a checkpoint without a saved configuration: nothing to compare
        return
    free = (*RESUME_FREE, *allow)

    def compared(key: str) -> bool:
        if key.split(".")[0] not in RESUME_CHECKED:
            return False
        return not any(key == f or key.startswith(f"{f}.") for f in free)

    old, new = _flatten(saved), _flatten(config)
    diffs = [
        f"{key}: the run has {old[key]!r}, this resume {new[key]!r}"
        for key in sorted(old.keys() & new.keys())
        if compared(key) and old[key] != new[key]
    ]
    if diffs:
        raise CheckpointMismatchError(
            f"resume={str(path)!r} would change what the run learns ({'; '.join(diffs)}). "
            f"Resume with the run's own settings (config.json in its run directory: pass the "
            f"same experiment and overrides, changing only algo.total_frames), start a new run, "
            f"or name the keys you mean to change: resume_allow=[{', '.join(d.split(':')[0] for d in diffs)}]"
        )


def start_run_checkpointer(checkpoint, cfg, run_dir: Path, architecture: dict):
    """The run's :class:`~torchrl.checkpoint.RunCheckpointer`, restored from ``cfg.resume``.

    Resolves ``cfg.resume`` (run directory, ``checkpoints/`` or one checkpoint), refuses a
    checkpoint of another architecture, restores every component and writes ``config.json``.
    A fresh start (no ``resume``) refuses a run directory that holds an earlier run's
    checkpoints, and empties the csv logs a run killed before its first checkpoint left.
    """
    resume_path = resolve_resume(cfg.resume, quarantine=True) if cfg.resume else None
    # temporaries of a killed save, whether this run resumes or starts again in the same place
    rotation_dir = resume_path.parent if resume_path is not None else Path(run_dir) / "checkpoints"
    if rotation_dir.is_dir():
        _clean_partial_saves(rotation_dir)
        earlier = _rotated(rotation_dir)
        if resume_path is None and earlier:
            # a fresh run here would rotate its checkpoints in among the earlier run's (newer
            # steps survive the rotation): a later resume= would silently continue that run
            raise CheckpointMismatchError(
                f"run directory {str(run_dir)!r} already holds checkpoints of an earlier run "
                f"({earlier[-1][1].name}): continue it with resume={run_dir}, or start this run "
                f"in another directory (hydra.run.dir=...) or after removing its checkpoints/"
            )
    if resume_path is not None:
        check_architecture(resume_path, architecture)
        if "config" in checkpoint.components:
            check_resume_config(
                resume_path,
                checkpoint.components["config"],
                allow=list(getattr(cfg, "resume_allow", None) or ()),
            )
    checkpointer = FinalStateRunCheckpointer(
        checkpoint,
        directory=Path(run_dir) / "checkpoints",
        interval=cfg.checkpoint_every_frames,
        resume_path=resume_path,
        log_dir=Path(run_dir) / "logs",
    )
    if not checkpointer.restore():
        checkpointer.start_logs_afresh()  # a run killed before its first checkpoint logged some
    else:
        run_state = checkpoint.components.get("run_state")
        if isinstance(run_state, dict) and "eval_rows" in run_state:
            # eval.csv is the restored run's rows: rows evaluated after that checkpoint
            # belong to a trajectory that is being redone (they come back when evaluated
            # again), and must not survive when the resumed run evaluates nothing more
            from sdqn_torchrl.training.loop import _write_eval

            _write_eval(Path(run_dir), run_state["eval_rows"])
    config = checkpoint.components.get("config", {})
    atomic_write_json(Path(run_dir) / "config.json", config, default=str)
    return checkpointer
