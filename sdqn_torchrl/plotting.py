"""Compare training runs: learning curves of several run directories in one figure and table.

A run directory is what ``sdqn-train`` writes (``eval.csv``; the CSV logger's
``logs/<experiment>/scalars/train/*.csv``). A Hydra multirun directory can be given as is: every
sub-directory holding an ``eval.csv`` is one run, labelled by its override string.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

__all__ = ["find_runs", "load_eval", "load_train_scalar", "compare_runs"]


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run directories under ``paths`` (a run directory itself, or a multirun sweep directory).

    Raises:
        FileNotFoundError: a path holds no ``eval.csv`` at any depth.
    """
    runs: list[Path] = []
    for p in map(Path, paths):
        if (p / "eval.csv").is_file():
            runs.append(p)
            continue
        found = sorted(q.parent for q in p.glob("**/eval.csv"))
        if not found:
            raise FileNotFoundError(
                f"{str(p)!r} holds no eval.csv: pass the run directories sdqn-train wrote "
                "(hydra.run.dir) or a multirun sweep directory"
            )
        runs.extend(found)
    return runs


def _float(value: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def load_eval(run_dir: str | Path) -> list[dict[str, float]]:
    """The rows of a run's ``eval.csv`` as floats (missing cells: nan)."""
    with (Path(run_dir) / "eval.csv").open() as f:
        return [{k: _float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def load_train_scalar(run_dir: str | Path, name: str) -> list[tuple[float, float]]:
    """``(frames, value)`` pairs of a CSV-logger training scalar (e.g. ``"reward"``), or ``[]``."""
    files = sorted(Path(run_dir).glob(f"logs/*/scalars/train/{name}.csv"))
    if not files:
        return []
    with files[0].open() as f:
        return [(_float(a), _float(b)) for a, b in csv.reader(f)]


def _smooth(values: list[float], window: int) -> list[float]:
    out, acc = [], []
    for v in values:
        acc.append(v)
        if len(acc) > window:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def compare_runs(
    run_dirs: Sequence[str | Path],
    labels: Sequence[str] | None = None,
    out_png: str | Path | None = None,
    smooth: int = 10,
    max_frames: float | None = None,
) -> str:
    """Plot the runs' greedy-evaluation and training curves against frames; return a markdown table.

    Panels: completion degree, legs completed per evaluation job (when logged), training reward per
    agent-step and collisions per agent-step (when the CSV logger ran; smoothed over ``smooth``
    points). The table has, per run, the frames, updates and wall clock of the last evaluation,
    the best completion degree and the last row's metrics. ``max_frames`` cuts every run at the
    same budget (rows and points beyond it are ignored), to compare runs of different lengths.

    Examples:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / "eval.csv").write_text("frames,updates,wall_clock,completion_degree\\n0,0,1,0.5\\n")
        >>> print(compare_runs([d], ["a"]).splitlines()[2])
        | a | 0 | 0 | 1 | 0.500 | 0.500 | - | - | - |
    """
    runs = [Path(p) for p in run_dirs]
    labels = list(labels) if labels is not None else [p.name for p in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(labels)} labels for {len(runs)} runs")
    limit = math.inf if max_frames is None else float(max_frames)
    evals = [[r for r in load_eval(p) if r.get("frames", 0.0) <= limit] for p in runs]

    if out_png is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        panels = [("completion degree", "completion_degree"), ("legs completed / job", "legs")]
        panels += [("train reward / agent-step", "reward"), ("collisions / agent-step", "coll")]
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4))
        for label, rows in zip(labels, evals):
            x = [r.get("frames", math.nan) for r in rows]
            axes[0].plot(x, [r.get("completion_degree", math.nan) for r in rows], "o-", label=label)
            axes[1].plot(x, [r.get("legs_completed", math.nan) for r in rows], "o-", label=label)
        for label, run in zip(labels, runs):
            for ax, name in ((axes[2], "reward"), (axes[3], "collisions_per_step")):
                pts = [(a, b) for a, b in load_train_scalar(run, name) if a <= limit]
                if pts:
                    ax.plot([a for a, _ in pts], _smooth([b for _, b in pts], smooth), label=label)
        for ax, (title, _) in zip(axes, panels):
            ax.set_title(title)
            ax.set_xlabel("frames")
        axes[0].set_ylim(-0.02, 1.02)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out_png, dpi=110)
        plt.close(fig)

    def fmt(v: float, spec: str) -> str:
        return "-" if v is None or v != v else format(v, spec)

    lines = [
        "| run | frames | updates | wall clock (s) | best completion | last completion | "
        "last legs / job | last action length | last stuck fraction |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, rows in zip(labels, evals):
        if not rows:
            lines.append(f"| {label} | - | - | - | - | - | - | - | - |")
            continue
        last = rows[-1]
        best = max(r.get("completion_degree", math.nan) for r in rows)
        lines.append(
            f"| {label} | {fmt(last.get('frames'), '.0f')} | {fmt(last.get('updates'), '.0f')} | "
            f"{fmt(last.get('wall_clock'), '.0f')} | {fmt(best, '.3f')} | "
            f"{fmt(last.get('completion_degree'), '.3f')} | "
            f"{fmt(last.get('legs_completed'), '.1f')} | {fmt(last.get('action_length'), '.1f')} | "
            f"{fmt(last.get('stuck_fraction'), '.2f')} |"
        )
    return "\n".join(lines) + "\n"
