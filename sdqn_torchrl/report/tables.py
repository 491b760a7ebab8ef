"""The report's table sections: Table I (architecture), Table II (CR and job metrics per fleet
size), CR against T, Table III analogues (latency, energy estimates) and the planner baselines."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

from sdqn_torchrl.report.readers import (
    _CONVERSION_FILES,
    NOT_RUN,
    _architecture_of,
    _evaluations,
    _first_with,
    _fleet_runs,
    _fmt,
    _table,
    architecture_rows,
    read_conversion,
    run_dirs,
)

__all__ = []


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


def _export_energy(entry) -> tuple[Path | None, dict, dict]:
    """``(export.json, its energy record, model -> estimated uJ)`` of a ``fleet_runs`` entry
    (the first directory with an export); ``(None, {}, {})`` if none has one."""
    run = _first_with(run_dirs(entry), "export/export.json")
    if run is None:
        return None, {}, {}
    path = run / "export" / "export.json"
    energy = json.loads(path.read_text()).get("energy", {})
    estimates = {
        e["model"]: e["estimated_uJ"]
        for e in energy.get("estimates", [])
        if not isinstance(e["estimated_uJ"], list)  # ranges have no single cell
    }
    return path, energy, estimates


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
        exp, energy, est = _export_energy(entry)
        if exp is None:
            body.append([agvs, NOT_RUN, "-", "-", "-", "-"])
            continue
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
    lines += _decision_latency(cfg)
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


def _decision_latency(cfg) -> list[str]:
    """Latency per decision *with* the PIBT shield (rows of ``cfg.decisions``) beside the energy
    estimate: the shield runs on the host CPU next to the chip, and per warehouse step it plans
    for every AGV, so a per-decision figure that leaves it out understates the deployed cost."""
    path = Path(cfg.decisions) if getattr(cfg, "decisions", None) else None
    title = ["### Per decision including the PIBT shield (host CPU)", ""]
    if path is None or not path.is_file():
        return title + [f"Decision latency with the shield: {NOT_RUN}.", ""]
    data = json.loads(path.read_text())
    speck = {
        str(r["agvs"]): 1e3 * float(r["latency_ms"])
        for r in cfg.paper.get("table3", [])
        if r.get("device") == "Speck"
    }
    body = []
    for row in data["rows"]:
        if row["shield"] != "pibt" or row["policy"] not in ("ann", "snn"):
            continue
        agvs, jobs = int(row["agvs"]), int(row["jobs"])
        per_decision = 1e3 / (jobs * agvs)  # ms per batched step -> us per AGV decision
        net_us = row["network_ms_per_step"] * per_decision
        shield_us = row["planner_or_shield_ms_per_step"] * per_decision
        _, _, est = _export_energy(cfg.fleet_runs.get(str(agvs)))
        body.append(
            [
                agvs,
                row["policy"].upper(),
                f"{net_us:,.1f}",
                f"{shield_us:,.1f}",
                f"{net_us + shield_us:,.1f}",
                f"{100 * shield_us / (net_us + shield_us):.1f}%",
                f"{row['planner_or_shield_ms_per_step'] * 1e3 / jobs:,.1f}",
                _fmt(est.get(row["policy"].upper())),
                _fmt(speck.get(str(agvs)), digits=0) if row["policy"] == "snn" else "-",
            ]
        )
    header = data.get("header", {})
    lines = title + [
        "Measured on this machine's CPU by the comparison script (test jobs, one batch; "
        f"{header.get('cpu', 'CPU not recorded')}, {header.get('threads', '?')} thread(s)): the "
        "network's time per AGV decision (the SNN simulated by sinabs on the CPU, not on a chip) "
        "and the shield's (PIBT, which plans all AGVs of a warehouse in one call). The energy "
        "ESTIMATE covers the network only; the shield's CPU energy is not estimated. The paper's "
        "Speck latency is its published figure, beside the shield time a deployment adds to it.",
        "",
    ]
    lines += _table(
        [
            "AGVs",
            "network",
            "network us / decision (CPU)",
            "shield us / decision",
            "total us / decision",
            "shield share",
            "shield us / warehouse step",
            "ESTIMATED network uJ (45 nm)",
            "paper's Speck latency (us, published)",
        ],
        body,
    )
    return lines + [f"Source: `{path}`.", ""]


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
