"""The skeleton every training loop shares: setup, evaluation cadence, checkpoints, artefacts.

A training function (:func:`~sdqn_torchrl.training.train_dqn`,
:func:`~sdqn_torchrl.training.train_policy_gradient`) keeps what is its own (networks, loss,
replay, the update, readable in one function) and hands the rest to a :class:`TrainingRun`,
in the spirit of torchrl's trainer hooks or BenchMARL's experiment, but small::

    with TrainingRun(cfg, run_dir, run_state, on_eval) as run:   # SIGINT/SIGTERM -> run.stop
        run.start(checkpoint, architecture)   # resume, logger, progress bar, wall clock
        for batch in collector:
            ...                                # the algorithm's update
            if run.end_of_batch(frames, batch, stats, postfix, evaluate):
                break                          # stop signal or algo.total_frames reached
        run.finish(evaluate, final_step)       # last evaluation, forced checkpoint
    final = run.close(net, architecture, summary)  # learning_curve.png, policy.pt, summary.json

``run_state`` is the checkpointed dict of counters (``frames``, ``updates``, ``episodes``,
``wall_clock``, ``eval_rows``, ``next_eval``); :meth:`TrainingRun.evaluate` scores the greedy
policy on the validation jobs and keeps ``policy_best.pt`` (:func:`record_evaluation`).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.checkpoint import StopOnSignal
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sdqn_torchrl._io import atomic_savefig, atomic_torch_save, atomic_write, atomic_write_json
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.training.resume import start_run_checkpointer
from sdqn_torchrl.training.run_logger import RunLogger

__all__ = ["TrainingRun", "config_dict", "plot_curve", "record_evaluation", "check_batch"]


def check_batch(cfg: Any) -> None:
    """``algo.frames_per_batch`` must hold whole env steps of every warehouse."""
    if cfg.algo.frames_per_batch % cfg.env.num_envs:
        raise ValueError(
            f"algo.frames_per_batch ({cfg.algo.frames_per_batch}) must be a multiple of "
            f"env.num_envs ({cfg.env.num_envs}): each batch holds whole env steps of every "
            "warehouse"
        )


def config_dict(cfg: Any) -> dict:
    """``cfg`` as a plain dict (a dataclass, Hydra's DictConfig or a namespace)."""
    if is_dataclass(cfg):
        return asdict(cfg)
    try:
        from omegaconf import OmegaConf

        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except Exception:  # pragma: no cover - plain objects
        return dict(vars(cfg))


class TrainingRun:
    """The parts of a training run that do not depend on the algorithm (see the module doc).

    Args:
        cfg: the run's config (``threads``, ``progress``, ``eval``, ``logger``, ``algo``).
        run_dir: output directory (created).
        run_state: the checkpointed counters, filled in place (resume restores them).
        on_eval: callback receiving each evaluation row.

    Examples:
        >>> import tempfile
        >>> from sdqn_torchrl.config import TrainConfig
        >>> state = {"frames": 0, "updates": 0, "episodes": 0, "wall_clock": 0.0,
        ...          "eval_rows": [], "next_eval": 0}
        >>> with TrainingRun(TrainConfig(progress=False), tempfile.mkdtemp(), state) as run:
        ...     run.stop.requested
        False
    """

    def __init__(
        self,
        cfg: Any,
        run_dir: str | Path,
        run_state: dict,
        on_eval: Callable[[dict], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.run_state = run_state
        self.on_eval = on_eval
        self.checkpointer = self.logger = self.bar = None
        self.eval_env = None
        self.started = time.perf_counter()
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))

    def __enter__(self) -> TrainingRun:
        self._signals = StopOnSignal()
        self.stop = self._signals.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._signals.__exit__(*exc)

    def start(self, checkpoint: Any, architecture: dict, eval_env: Any = None) -> None:
        """Resume from (or start) the run's checkpoints, open the logger and progress bar."""
        cfg = self.cfg
        self.eval_env = eval_env
        self.checkpointer = start_run_checkpointer(checkpoint, cfg, self.run_dir, architecture)
        self.logger = RunLogger(cfg.logger, self.run_dir, exp_name=str(cfg.experiment))
        self.started = time.perf_counter() - self.run_state["wall_clock"]
        if cfg.progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(
                total=cfg.algo.total_frames,
                initial=self.run_state["frames"],
                desc="frames",
                dynamic_ncols=True,
            )

    def elapsed(self) -> float:
        """Wall-clock seconds of the run, over all its resumed parts."""
        return time.perf_counter() - self.started

    def log(self, stats: dict) -> None:
        """Scalars to the run's logger at the current frame."""
        self.logger.log_scalars(stats, step=self.run_state["frames"])

    def evaluate(
        self,
        actor: nn.Module,
        net: nn.Module,
        architecture: dict,
        counters: Iterable[str] = (),
        extra: dict | None = None,
    ) -> dict:
        """The greedy policy on the validation jobs (never test jobs): one ``eval.csv`` row.

        The row holds ``frames``, ``updates``, the run-state ``counters``, ``episodes``,
        ``wall_clock``, ``extra`` and the metrics; it is recorded (keep-best, log, CSV).
        """
        cfg, state = self.cfg, self.run_state
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            # validation jobs: eval.csv, keep-best and stopping BC decide on them (never test)
            metrics = evaluate_policy(
                self.eval_env,
                actor,
                seed=self.eval_env.job_stream[1],
                max_agent_actions=cfg.eval.max_agent_actions,
                threads=cfg.eval.threads,
            )
        row = {
            "frames": state["frames"],
            "updates": state["updates"],
            **{k: state[k] for k in counters},
            "episodes": state["episodes"],
            "wall_clock": round(self.elapsed(), 1),
            **(extra or {}),
            **metrics.summary(),
        }
        return record_evaluation(
            row, state, self.run_dir, net, architecture, self.logger, self.on_eval
        )

    def end_of_batch(
        self,
        frames: int,
        batch: TensorDictBase,
        stats: Callable[[], dict],
        postfix: dict,
        evaluate: Callable[[], dict],
    ) -> bool:
        """After a batch's update: log, progress bar, evaluation cadence, checkpoint.

        ``stats()`` gives the algorithm's ``train/...`` scalars (called on logging batches
        only); reward, collisions per step and frames/s follow. Returns whether to stop (a
        signal, or ``algo.total_frames`` reached).
        """
        cfg, state = self.cfg, self.run_state
        state["wall_clock"] = self.elapsed()
        if state["frames"] % max(1, cfg.logger.log_every_frames) < frames:
            scalars = dict(stats())
            scalars.update(
                {
                    "train/reward": float(batch.get(("next", "agents", "reward")).mean()),
                    "train/collisions_per_step": float(
                        batch.get(("next", "agents", "collision")).float().mean()
                    ),
                    "train/fps": state["frames"] / max(state["wall_clock"], 1e-6),
                }
            )
            self.log(scalars)
        if self.bar is not None:
            self.bar.update(frames)
            last = state["eval_rows"][-1] if state["eval_rows"] else {}
            self.bar.set_postfix(**postfix, cd=f"{last.get('completion_degree', float('nan')):.2f}")
        if state["frames"] >= state["next_eval"]:
            evaluate()
            state["next_eval"] = state["frames"] + cfg.eval.every_frames
        self.checkpointer.save(state["frames"])
        return self.stop.requested or state["frames"] >= cfg.algo.total_frames

    def finish(self, evaluate: Callable[[], dict], final_step: int) -> None:
        """Evaluate the final weights (unless just done or interrupted), force a checkpoint."""
        state = self.run_state
        if not self.stop.requested and (
            not state["eval_rows"] or state["eval_rows"][-1]["frames"] != state["frames"]
        ):
            evaluate()
        state["wall_clock"] = self.elapsed()
        self.checkpointer.save(final_step, force=True)

    def close(self, net: nn.Module, architecture: dict, summary: dict) -> dict:
        """Write ``learning_curve.png``, ``policy.pt`` and ``summary.json`` (the last
        evaluation row updated with ``summary``); return that summary."""
        if self.bar is not None:
            self.bar.close()
        self.logger.close()
        rows = self.run_state["eval_rows"]
        plot_curve(rows, self.run_dir / "learning_curve.png")
        atomic_torch_save(
            {"state_dict": net.state_dict(), "architecture": architecture},
            self.run_dir / "policy.pt",
        )
        final = dict(rows[-1]) if rows else {}
        final.update(summary)
        atomic_write_json(self.run_dir / "summary.json", final)
        return final


def plot_curve(rows: list[dict], path: Path) -> None:
    """Completion degree and action length of the evaluations (``learning_curve.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return
    # the paper plots against training episodes; a behaviour-cloning stage has none, so runs
    # with one are plotted against frames
    use_frames = any(r.get("bc_updates", 0) for r in rows)
    x = [r["frames"] if use_frames else r["episodes"] for r in rows]
    xlabel = "frames (env steps x warehouses)" if use_frames else "training episodes"
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(x, [r["completion_degree"] for r in rows], marker="o")
    ax[0].set_xlabel(xlabel)
    ax[0].set_ylabel("completion degree")
    ax[0].set_ylim(-0.02, 1.02)
    ax[1].plot(x, [r["action_length"] for r in rows], marker="o", color="tab:orange")
    ax[1].set_xlabel(xlabel)
    ax[1].set_ylabel("action length (finished jobs)")
    fig.suptitle("greedy evaluation on fresh jobs")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


def record_evaluation(
    row: dict,
    run_state: dict,
    run_dir: Path,
    net: nn.Module,
    architecture: dict,
    logger: RunLogger,
    on_eval: Callable[[dict], None] | None = None,
) -> dict:
    """Append an evaluation row: keep ``policy_best.pt``, log it, rewrite ``eval.csv``.

    "Best" ranks by completion degree, then by shorter action length (unfinished: last).
    """
    run_state["eval_rows"].append(row)
    length = row["action_length"]
    key = (row["completion_degree"], -length if length == length else -math.inf)
    if not run_state.get("best") or key > tuple(run_state["best"]):
        run_state["best"] = list(key)
        atomic_torch_save(
            {"state_dict": net.state_dict(), "architecture": architecture, "eval": row},
            run_dir / "policy_best.pt",
        )
    logger.log_scalars(
        {f"eval/{k}": v for k, v in row.items() if isinstance(v, (int, float))},
        step=run_state["frames"],
    )
    _write_eval(run_dir, run_state["eval_rows"])
    if on_eval is not None:
        on_eval(row)
    return row


def _write_eval(run_dir: Path, rows: list[dict]) -> None:
    with atomic_write(run_dir / "eval.csv", newline="") as f:
        # Union of the rows' keys (a run resumed by a newer version may log more columns), in
        # the newest row's order: rows restored from a checkpoint may come back key-sorted.
        fields = list(dict.fromkeys(k for row in reversed(rows) for k in row))
        writer = csv.DictWriter(f, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
