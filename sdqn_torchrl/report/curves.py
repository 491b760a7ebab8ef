"""The learning-curve sections: CL and algorithm comparisons cut to one frame budget."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sdqn_torchrl.report.readers import (
    NOT_RUN,
    _first_file,
    _fmt,
    _table,
    read_eval_csv,
)

__all__ = ["cut_to_budget"]


_CURVE_KEYS = {"agvs", "cl", "eval_csv", "max_frames", "note"}
#: two runs' budgets count as equal within this fraction (evaluations fall on batch multiples)
_BUDGET_TOLERANCE = 0.02


def _curve_spec(spec: Any, where: str) -> dict:
    """One curve entry as a plain dict; an unknown key is an error naming the known ones."""
    spec = dict(spec or {})
    unknown = sorted(set(spec) - _CURVE_KEYS)
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {unknown}; an entry has {sorted(_CURVE_KEYS)} "
            f"(max_frames: cut the curve at that budget; note: shown in the table)"
        )
    return spec


def cut_to_budget(rows: list[dict], max_frames: float | None) -> list[dict]:
    """The evaluation rows of a run up to ``max_frames`` frames (all of them for ``None``):
    a longer run compared at another run's budget.

    Examples:
        >>> rows = [{"frames": 50.0}, {"frames": 100.0}, {"frames": 150.0}]
        >>> [r["frames"] for r in cut_to_budget(rows, 100)]
        [50.0, 100.0]
    """
    if max_frames is None:
        return rows
    return [r for r in rows if r["frames"] <= max_frames]


def _budget(rows: list[dict]) -> float:
    return rows[-1]["frames"] if rows else 0.0


def _budgets_equal(budgets: Sequence[float]) -> bool:
    return bool(budgets) and max(budgets) - min(budgets) <= _BUDGET_TOLERANCE * max(budgets)


def _curve_grid(panels: list[tuple[str, dict]], path: Path, title: str) -> None:
    """One row per panel (completion, legs per job, action length against frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(panels), 3, figsize=(13, 3.1 * len(panels) + 0.6), squeeze=False)
    for (row_title, groups), ax in zip(panels, axes):
        finished = False
        for label, (rows, style) in groups.items():
            x = [r["frames"] for r in rows]
            for a, key in zip(ax, ("completion_degree", "legs_completed", "action_length")):
                y = [r.get(key, math.nan) for r in rows]
                a.plot(x, y, style, marker=".", label=label)
            finished |= any(isinstance(v, float) and not math.isnan(v) for v in y)
        if not finished:
            ax[2].text(0.5, 0.5, "no finished job", ha="center", transform=ax[2].transAxes)
        ax[0].set_ylabel("completion degree")
        ax[0].set_ylim(-0.02, 1.02)
        ax[1].set_ylabel("legs completed per job (of 300)")
        ax[2].set_ylabel("action length (finished jobs)")
        for a in ax:
            a.set_title(row_title, fontsize=9)
            a.set_xlabel("frames (env steps x 16 warehouses)")
            a.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


_CURVE_HEADER = [
    "run",
    "frames",
    "best completion %",
    "last completion %",
    "best legs / job",
    "last legs / job",
    "action length (best / last)",
    "source",
]


def _summary_rows(label: str, path: Path, rows: list[dict], full: list[dict], note: str) -> list:
    best = max(rows, key=lambda r: r["completion_degree"]) if rows else {}
    last = rows[-1] if rows else {}
    frames = f"{_budget(rows):,.0f}"
    if len(rows) < len(full):
        frames += f" (first of {_budget(full):,.0f})"
    legs = [r.get("legs_completed", math.nan) for r in rows]
    legs = [v for v in legs if isinstance(v, float) and not math.isnan(v)]
    return [
        label,
        frames,
        _fmt(best.get("completion_degree"), pct=True),
        _fmt(last.get("completion_degree"), pct=True),
        _fmt(max(legs) if legs else None, digits=1),
        _fmt(last.get("legs_completed"), digits=1),
        f"{_fmt(best.get('action_length'), digits=1)} / {_fmt(last.get('action_length'), digits=1)}",
        f"`{path}`" + (f" ({note})" if note else ""),
    ]


def _read_curve(spec: dict) -> tuple[Path | None, list[dict], list[dict]]:
    """(file, rows up to the entry's budget, all rows) of one curve entry."""
    path = _first_file(spec.get("eval_csv"))
    if path is None:
        return None, [], []
    full = read_eval_csv(path)
    return path, cut_to_budget(full, spec.get("max_frames")), full


def _frame_range(budgets: list[float]) -> str:
    lo, hi = min(budgets), max(budgets)
    return f"{lo:,.0f}" if lo == hi else f"{lo:,.0f}-{hi:,.0f}"


def _budget_line(what: str, budgets: dict[str, float]) -> str:
    listed = ", ".join(f"{k} {v:,.0f}" for k, v in budgets.items())
    if len(budgets) < 2:
        return f"{what}: {listed or 'no run'} frames."
    if _budgets_equal(list(budgets.values())):
        return f"{what}: same budget ({listed} frames)."
    return f"{what}: **budgets differ** ({listed} frames): not a like-for-like comparison."


def _section_curves(cfg, out_dir: Path) -> list[str]:
    lines = ["## Effect of the collision limit CL (the paper's Fig. 4)", ""]
    by_size: dict[int, dict] = {}
    body, budget_lines = [], []
    styles = {1: "C3--", 10: "C2:", 40: "C0-"}  # one colour and line style per CL
    specs = [_curve_spec(run, f"cl_runs[{i}]") for i, run in enumerate(cfg.cl_runs)]
    for spec in sorted(specs, key=lambda r: (int(r["agvs"]), int(r["cl"]))):
        label = f"{spec['agvs']} AGV, CL={spec['cl']}"
        path, rows, full = _read_curve(spec)
        if path is None:
            body.append([label, NOT_RUN, *["-"] * (len(_CURVE_HEADER) - 2)])
            continue
        group = by_size.setdefault(int(spec["agvs"]), {})
        legend = f"CL={spec['cl']}: {_budget(rows):,.0f} frames"
        group[legend] = (rows, styles.get(int(spec["cl"]), "-"))
        body.append(_summary_rows(label, path, rows, full, spec.get("note", "")))
    panels = []
    for agvs, group in by_size.items():
        budgets = {k.split(":")[0]: _budget(rows) for k, (rows, _) in group.items()}
        same = _budgets_equal(list(budgets.values()))
        tag = (
            " (one CL only)"
            if len(group) < 2
            else " (same budget)"
            if same
            else " (budgets differ)"
        )
        panels.append((f"{agvs} AGV{tag}", group))
        budget_lines.append(f"* {_budget_line(f'{agvs} AGV', budgets)}")
    if panels:
        _curve_grid(
            panels,
            out_dir / "cl_curves.png",
            "unguided DDQN (paper preset), greedy evaluation on the validation jobs: CL=1 vs CL=40",
        )
        lines += ["![CL curves](cl_curves.png)", ""]
    lines += _table(_CURVE_HEADER, body)
    if budget_lines:
        lines += ["", *budget_lines, ""]
    lines += ["## DQN alternatives, 1 AGV (the paper's Fig. 6: CL=10)", ""]
    groups, body, budgets, cls = {}, [], {}, set()
    for name, spec in cfg.algorithm_runs.items():
        spec = _curve_spec(spec, f"algorithm_runs[{name}]")
        label = f"{name} (CL={spec.get('cl', '?')})"
        path, rows, full = _read_curve(spec)
        if path is None:
            body.append([label, NOT_RUN, *["-"] * (len(_CURVE_HEADER) - 2)])
            continue
        groups[f"{label}: {_budget(rows):,.0f} frames"] = (rows, f"C{len(groups)}-")
        budgets[str(name)] = _budget(rows)
        cls.add(spec.get("cl"))
        body.append(_summary_rows(label, path, rows, full, spec.get("note", "")))
    if groups:
        same = _budgets_equal(list(budgets.values())) and len(cls) == 1
        cl = f"CL={next(iter(cls))}" if len(cls) == 1 else "CL differs"
        title = f"1 AGV, {cl}, " + (
            _frame_range(list(budgets.values())) + " frames each" if same else "budgets differ"
        )
        _curve_grid([(title, groups)], out_dir / "algorithms.png", "greedy evaluation: " + title)
        lines += ["![algorithms](algorithms.png)", ""]
    lines += _table(_CURVE_HEADER, body)
    if budgets:
        lines += ["", _budget_line("Algorithms", budgets)]
        if len(cls) > 1:
            lines += [f"**Collision limits differ** ({sorted(cls, key=str)}): not like for like."]
        lines += [""]
    return lines
