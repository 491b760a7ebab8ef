"""Rebuild the paper's evidence from existing run directories, next to the paper's own numbers.

:func:`build_report` reads only files that earlier commands wrote (``conversion*.csv``,
``evaluation.json`` / ``shields.json``, ``eval.csv``, ``export/export.json``, benchmark
markdown) and writes ``README.md`` plus figures into ``cfg.out_dir``: Table I (architecture and
parameter count, from the model itself), Table II (CR and completion / action length per fleet
size, k and distillation), the CR-vs-T figure, the CL figure, the algorithm comparison,
Table III analogues (latency measured here, energy ESTIMATES) beside the paper's hardware numbers,
and the planner baselines. Every cell names the file it came from; a run that is missing is a
"not run" row, never a number. No training, no evaluation: it runs in seconds.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = [
    "architecture_rows",
    "read_conversion",
    "read_evaluations",
    "read_eval_csv",
    "cut_to_budget",
    "run_dirs",
    "build_report",
]

NOT_RUN = "not run"
# preference order; conversion_table2_multi.csv: the protocol's Table II sweep (results/protocol_1agv)
_CONVERSION_FILES = ("conversion_full.csv", "conversion.csv", "conversion_table2_multi.csv")


# ------------------------------------------------------------------ readers
def architecture_rows(
    in_channels: int = 5, num_actions: int = 5, grid_shape: Sequence[int] = (16, 16)
) -> tuple[list[dict], int]:
    """Table I from the model: one row per conv layer (components, output shape, parameters).

    Returns ``(rows, total parameters)``. Shapes come from a forward pass with hooks, so they are
    the network's, not a transcription.

    Examples:
        >>> rows, total = architecture_rows()
        >>> len(rows), rows[0]["shape"], rows[-1]["shape"]
        (9, '32x16x16', '5x1x1')
    """
    from sdqn_torchrl.modules import PaperQNet

    net = PaperQNet(in_channels, num_actions, tuple(grid_shape)).eval()
    layers = list(net.net)
    shapes: dict[int, tuple[int, ...]] = {}
    hooks = [
        m.register_forward_hook(lambda mod, inp, out, i=i: shapes.__setitem__(i, out.shape[1:]))
        for i, m in enumerate(layers)
    ]
    with torch.no_grad():
        net(torch.zeros(1, in_channels, *grid_shape))
    for h in hooks:
        h.remove()
    rows: list[dict] = []
    for i, m in enumerate(layers):
        if isinstance(m, nn.Conv2d):
            k = "x".join(str(s) for s in m.kernel_size)
            rows.append(
                {
                    "layer": len(rows) + 1,
                    "components": f"{k} Conv",
                    "shape": "x".join(str(s) for s in shapes[i]),
                    "params": sum(p.numel() for p in m.parameters()),
                }
            )
        elif isinstance(m, nn.AvgPool2d) and rows:
            rows[-1]["components"] += " + AvgPool"
            rows[-1]["shape"] = "x".join(str(s) for s in shapes[i])
    return rows, sum(p.numel() for p in net.parameters())


def _conversion_file(run: Path) -> Path | None:
    for name in _CONVERSION_FILES:
        if (run / name).is_file():
            return run / name
    return None


def read_conversion(run: Path, timesteps: int = 4, spike_mode: str = "multi") -> dict:
    """``{"scale": {(network, k): cr}, "timesteps": {network: [(T, cr), ...]}, "file": path}``
    from a run's conversion CSV (``conversion_full.csv`` preferred, then ``conversion.csv``, then
    ``conversion_table2_multi.csv``)."""
    path = _conversion_file(run)
    if path is None:
        return {}
    out: dict[str, Any] = {"scale": {}, "timesteps": {}, "file": str(path)}
    with path.open() as f:
        for r in csv.DictReader(f):
            if r["spike_mode"] != spike_mode:
                continue
            if r["sweep"] == "scale" and int(r["timesteps"]) == timesteps:
                out["scale"][(r["network"], float(r["k"]))] = float(r["cr"])
            elif r["sweep"] == "timesteps":
                out["timesteps"].setdefault(r["network"], []).append(
                    (int(r["timesteps"]), float(r["cr"]))
                )
    return out


def read_evaluations(run: Path) -> list[dict]:
    """Job-metric rows of a run: ``shields.json`` (policy x shield, written by
    ``benchmarks/fleet_eval.py``) and ``evaluation.json`` / ``evaluation_*.json`` (``sdqn-eval``,
    with ``eval.output_suffix``)."""
    rows: list[dict] = []
    shields = run / "shields.json"
    if shields.is_file():
        data = json.loads(shields.read_text())
        for policy, by_shield in data.get("results", {}).items():
            for shield, m in by_shield.items():
                rows.append({"policy": policy, "shield": shield, **m, "file": str(shields)})
    # evaluation_<suffix>.json: sdqn-eval eval.output_suffix=_<suffix> (one per policy / filter)
    for ev in [run / "evaluation.json", *sorted(run.glob("evaluation_*.json"))]:
        if not ev.is_file():
            continue
        for policy, m in json.loads(ev.read_text()).items():
            shield = (
                m.get("safety_fallback", "stay") if m.get("safety_filter") else "none"
            )  # evaluation.json of sdqn-eval: the paper's stop filter unless said otherwise
            rows.append(
                {
                    "policy": policy,
                    "shield": shield,
                    **{k: v for k, v in m.items() if k != "jobs_detail"},
                    "file": str(ev),
                }
            )
    return rows


def read_eval_csv(path: Path) -> list[dict]:
    """The rows of a training run's ``eval.csv`` (numbers as floats)."""
    rows = []
    with Path(path).open() as f:
        for r in csv.DictReader(f):
            rows.append({k: _num(v) for k, v in r.items()})
    return rows


def _num(value: str):
    try:
        return float(value)
    except (TypeError, ValueError):
        return value


def _fmt(value, pct: bool = False, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, str):
        return value
    return f"{100 * value:.{digits}f}" if pct else f"{value:,.{digits}f}"


# ------------------------------------------------------------------ sections
def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _section_table1(cfg) -> list[str]:
    rows, total = architecture_rows(5, 5)
    paper = {int(r["layer"]): r for r in cfg.paper.get("table1", [])}
    out = [
        "## Table I: architecture of the DQN",
        "",
        "From `sdqn_torchrl.modules.PaperQNet(5, 5, (16, 16))` (forward-pass hooks); the paper's "
        "shapes from its Table I (`conf/report/paper.yaml`).",
        "",
    ]
    body = []
    for r in rows:
        p = paper.get(r["layer"], {})
        body.append(
            [
                r["layer"],
                r["components"],
                r["shape"],
                p.get("shape", "-"),
                "yes" if p.get("shape", "").replace("(4)", "") == r["shape"] else "no",
                f"{r['params']:,}",
            ]
        )
    out += _table(["layer", "components", "shape", "paper shape", "same", "parameters"], body)
    out.append(f"Parameters: **{total:,}** (5 input planes, 5 actions).")
    for run_name, run in _fleet_runs(cfg):
        arch = _architecture_of(run)
        if arch:
            out.append(
                f"- {run_name}: `{arch['file']}`: {arch['in_channels']} planes, "
                f"{arch['params']:,} parameters"
            )
    return out + [""]


def _architecture_of(run: Path) -> dict | None:
    for name in ("student.pt", "policy.pt"):
        path = run / name
        if path.is_file():
            payload = torch.load(path, map_location="cpu", weights_only=True)
            arch = payload.get("architecture", {})
            params = sum(v.numel() for v in payload["state_dict"].values())
            return {"file": str(path), "in_channels": arch.get("in_channels"), "params": params}
    return None


def run_dirs(entry: Any) -> list[Path]:
    """The run directories of one ``fleet_runs`` entry: ``null``, a path, or a list of paths
    (newest first: a file is read from the first directory that has it, and job rows of a
    later directory fill only the (policy, shield) pairs the earlier ones lack).

    Examples:
        >>> [str(p) for p in run_dirs(["runs/v2", "results/v1"])], run_dirs(None)
        (['runs/v2', 'results/v1'], [])
    """
    if not entry:
        return []
    if isinstance(entry, (str, Path)):
        return [Path(entry)]
    return [Path(p) for p in entry if p]


def _first_file(entry: Any) -> Path | None:
    """The first existing file of an ``eval_csv`` entry (a path or a list of them, newest first)."""
    return next((p for p in run_dirs(entry) if p.is_file()), None)


def _first_with(dirs: list[Path], *names: str) -> Path | None:
    """The first directory of ``dirs`` holding one of ``names``."""
    return next((d for d in dirs if any((d / n).is_file() for n in names)), None)


def _evaluations(dirs: list[Path]) -> list[dict]:
    rows, seen = [], set()
    for d in dirs:
        if not d.is_dir():
            continue
        for r in read_evaluations(d):
            key = (r["policy"], r["shield"])
            if key not in seen:
                seen.add(key)
                rows.append(r)
    return rows


def _fleet_runs(cfg) -> list[tuple[str, Path]]:
    out = []
    for agvs, entry in cfg.fleet_runs.items():
        run = _first_with(run_dirs(entry), "student.pt", "policy.pt")
        if run is not None:
            out.append((f"{agvs} AGV", run))
    return out


def _all_heldout_cr(dirs: list[Path]) -> str:
    """The deployed SNN's CR on every held-out state (``snn_all.json``), with its k, T and
    state count, from the first directory that has it; ``-`` if none does."""
    run = _first_with(dirs, "snn_all.json")
    if run is None:
        return "-"
    data = json.loads((run / "snn_all.json").read_text())
    return (
        f"{_fmt(data.get('conversion_rate'), pct=True)} (k={float(data.get('first_layer_scale', 0)):g}, "
        f"T={data.get('timesteps')}, {int(data.get('states', 0)):,}; `{run / 'snn_all.json'}`)"
    )


def _section_table2(cfg) -> list[str]:
    ks = [float(k) for k in cfg.scales]
    out = [
        f"## Table II: conversion rate and job results (T={cfg.timesteps}, multi-spike)",
        "",
        "CR = share of held-out states where the SNN's greedy action equals the ANN teacher's "
        "(ties count as misses). `raw` = the trained network converted directly (biases "
        "dropped), `distilled` = the bias-free hard-label student. Job results: test jobs of "
        "each run's `shields.json` / `evaluation.json`, the deployed SNN (its k) behind each "
        "shield; override rate = shield overrides per busy agent-step. The k columns are the "
        "conversion sweep on the first `convert.sweep_states` held-out states in collection "
        "order (one to a few whole held-out episodes); `CR all held-out` is the deployed SNN "
        "on every held-out state (`snn_all.json`, `convert.sweep_states=0`), the figure to "
        "quote where it exists.",
        "",
    ]
    header = [
        "AGVs",
        "distillation",
        *[f"CR k={k:g}" for k in ks],
        "CR all held-out (states)",
        "source",
        "paper CR k=1/3/5/7",
    ]
    body = []
    paper_rows = {(int(r["agvs"]), bool(r["distillation"])): r for r in cfg.paper.get("table2", [])}
    jobs_body = []
    for agvs, entry in cfg.fleet_runs.items():
        n = int(agvs)
        dirs = run_dirs(entry)
        run = _first_with(dirs, *_CONVERSION_FILES)
        conv = read_conversion(run, cfg.timesteps) if run is not None else {}
        for net, distilled in (("raw", False), ("distilled", True)):
            p = paper_rows.get((n, distilled), {})
            paper_cr = " / ".join(f"{v:.2f}" for v in p.get("cr", [])) or "-"
            if not conv:
                body.append(
                    [n, "yes" if distilled else "no", *[NOT_RUN] * len(ks), "-", "-", paper_cr]
                )
                continue
            cells = [_fmt(conv["scale"].get((net, k)), pct=True) for k in ks]
            whole = _all_heldout_cr(dirs) if distilled else "-"
            body.append(
                [n, "yes" if distilled else "no", *cells, whole, f"`{conv['file']}`", paper_cr]
            )
        evals = _evaluations(dirs)
        snn_k = _deployed_k(_first_with(dirs, "snn.json"))
        p = paper_rows.get((n, True), {})
        paper_job = _paper_job(p, snn_k)
        if not evals:
            jobs_body.append([n, NOT_RUN, "-", "-", "-", "-", "-", "-", paper_job, "-"])
        for e in evals:
            jobs_body.append(
                [
                    n,
                    e["policy"],
                    e["shield"],
                    int(e.get("jobs", 0)),
                    _fmt(e.get("completion_degree"), pct=True),
                    _fmt(e.get("finished_fraction"), pct=True, digits=0),
                    _fmt(e.get("action_length"), digits=1),
                    _fmt(e.get("override_rate"), pct=True),
                    paper_job if e["policy"] == "snn" else "-",
                    f"`{e['file']}`",
                ]
            )
    out += _table(header, body)
    out += [
        "Job results (completion degree, finished jobs, action length = summed busy-AGV "
        "actions of finished jobs; the paper's column is its distilled SNN at the same k):",
        "",
    ]
    out += _table(
        [
            "AGVs",
            "policy",
            "shield",
            "jobs",
            "completion %",
            "finished %",
            "action length",
            "override rate %",
            "paper (distilled SNN)",
            "source",
        ],
        jobs_body,
    )
    return out


def _deployed_k(run: Path | None) -> float | None:
    if run is None:
        return None
    path = run / "snn.json"
    if path.is_file():
        return float(json.loads(path.read_text())["first_layer_scale"])
    return None


def _paper_job(paper_row: dict, k: float | None) -> str:
    if not paper_row or k is None:
        return "-"
    jobs = dict(zip([1.0, 3.0, 5.0, 7.0], paper_row.get("job", [])))
    return str(jobs.get(k, "-"))


def _section_cr_vs_t(cfg, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(a, _first_with(run_dirs(p), *_CONVERSION_FILES)) for a, p in cfg.fleet_runs.items()]
    runs = [(a, r) for a, r in runs if r is not None]
    series = [(a, read_conversion(r, cfg.timesteps)) for a, r in runs]
    series = [(a, c) for a, c in series if c and c["timesteps"]]
    lines = ["## CR against time steps T (the paper's Fig. 5)", ""]
    if not series:
        return lines + [f"{NOT_RUN}: no run has a T sweep in its conversion CSV.", ""]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, net in zip(axes, ("raw", "distilled")):
        for agvs, conv in series:
            pts = conv["timesteps"].get(net)
            if pts:
                ax.plot([t for t, _ in pts], [c for _, c in pts], marker="o", label=f"{agvs} AGV")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("time steps T")
        ax.set_title(f"{net} ({'with' if net == 'distilled' else 'without'} distillation)")
        ax.set_ylim(0, 1.02)
        if ax.get_lines():
            ax.legend()
    axes[0].set_ylabel("conversion rate")
    fig.tight_layout()
    fig.savefig(out_dir / "cr_vs_timesteps.png", dpi=110)
    plt.close(fig)
    lines += ["![CR vs T](cr_vs_timesteps.png)", ""]
    ts = sorted({t for _, c in series for pts in c["timesteps"].values() for t, _ in pts})
    body = []
    for agvs, conv in series:
        for net, pts in conv["timesteps"].items():
            d = dict(pts)
            body.append([agvs, net, *[_fmt(d.get(t), pct=True) for t in ts], f"`{conv['file']}`"])
    return lines + _table(["AGVs", "network", *[f"T={t}" for t in ts], "source"], body)


#: keys of a ``cl_runs`` / ``algorithm_runs`` entry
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


def _read_latency(path: Path) -> list[dict]:
    rows = []
    for line in path.read_text().splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*([^|]+?)\s*\|\s*([\d.]+)\s*\|", line)
        if m:
            rows.append(
                {
                    "threads": int(m[1]),
                    "batch": int(m[2]),
                    "network": m[3],
                    "ms": float(m[4]),
                }
            )
    return rows


def _section_table3(cfg) -> list[str]:
    lines = [
        "## Table III analogues: latency measured here, energy ESTIMATED",
        "",
        "Latency per decision on this machine's CPU (no GPU, no Speck here). Energies are "
        "ESTIMATES from operation counts (45 nm constants, Horowitz ISSCC 2014), not "
        "measurements; the per-synop Speck range of older exports has no published source "
        "(NOTES section 4) and is left out.",
        "",
    ]
    if cfg.latency and Path(cfg.latency).is_file():
        rows = _read_latency(Path(cfg.latency))
        body = [[r["threads"], r["batch"], r["network"], f"{r['ms']:.3f}"] for r in rows]
        lines += _table(["threads", "batch", "network", "ms / decision (median)"], body)
        lines.append(f"Source: `{cfg.latency}`.")
        lines.append("")
    else:
        lines += [f"Latency: {NOT_RUN}.", ""]
    body = []
    for agvs, entry in cfg.fleet_runs.items():
        run = _first_with(run_dirs(entry), "export/export.json")
        exp = run / "export" / "export.json" if run is not None else None
        if exp is None or not exp.is_file():
            body.append([agvs, NOT_RUN, "-", "-", "-", "-"])
            continue
        energy = json.loads(exp.read_text()).get("energy", {})
        est = {
            e["model"]: e["estimated_uJ"]
            for e in energy.get("estimates", [])
            if not isinstance(e["estimated_uJ"], list)
        }
        body.append(
            [
                agvs,
                f"{energy.get('ann_macs', math.nan):,.0f}",
                f"{energy.get('snn_synops', math.nan):,.0f}",
                _fmt(est.get("ANN")),
                _fmt(est.get("SNN")),
                f"`{exp}`",
            ]
        )
    lines += _table(
        [
            "AGVs",
            "ANN MACs / decision",
            "SNN synops / decision (T=4)",
            "ESTIMATED ANN uJ (45 nm)",
            "ESTIMATED SNN uJ (45 nm)",
            "source",
        ],
        body,
    )
    paper = cfg.paper.get("table3", [])
    if paper:
        lines += [
            "The paper's own hardware numbers (RTX 4090 GPU and Speck, Table III; not reproduced "
            "here):",
            "",
        ]
        lines += _table(
            ["AGVs", "model", "device", "energy (mJ)", "latency (ms)"],
            [[r["agvs"], r["model"], r["device"], r["energy_mJ"], r["latency_ms"]] for r in paper],
        )
    return lines


def _section_planners(cfg) -> list[str]:
    lines = ["## Planner baselines", ""]
    for path in cfg.planners:
        p = Path(path)
        if not p.is_file():
            lines += [f"- `{path}`: {NOT_RUN}", ""]
            continue
        text = p.read_text().strip().splitlines()
        lines.append(f"From `{path}`:")
        lines.append("")
        # demote the file's headings below this section's
        lines += [("###" + ln.lstrip("#")) if ln.startswith("#") else ln for ln in text]
        lines.append("")
    return lines


def build_report(cfg: Any) -> Path:
    """Write ``cfg.out_dir/README.md`` and its figures; return the markdown path.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.ReportConfig` (or Hydra's DictConfig of it).
    """
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [
        "# The paper's evidence, rebuilt from this repository's runs",
        "",
        "Written by `sdqn-report` (`conf/report/paper.yaml` names the run directories and holds "
        "the paper's numbers, transcribed from its tables). Every number below is read from the "
        "file named next to it; rows without a run say `not run`.",
        "",
    ]
    lines += _section_table1(cfg)
    lines += _section_table2(cfg)
    lines += _section_cr_vs_t(cfg, out_dir)
    lines += _section_curves(cfg, out_dir)
    lines += _section_table3(cfg)
    lines += _section_planners(cfg)
    path = out_dir / "README.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path
