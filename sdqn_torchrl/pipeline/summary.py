"""The summary table of every stage that ran in a run directory (``pipeline_summary.md``)."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["summary_table"]


def summary_table(run_dir: Path) -> str:
    """Markdown summary of every stage that ran in ``run_dir``."""
    lines = ["| stage | metric | value |", "|---|---|---|"]

    def add(stage, metric, value):
        if isinstance(value, float):
            value = f"{value:.4g}"
        lines.append(f"| {stage} | {metric} | {value} |")

    ev = (
        json.loads((run_dir / "evaluation.json").read_text())
        if (run_dir / "evaluation.json").exists()
        else {}
    )
    for name in ("ann", "student", "snn"):
        if name in ev:
            r = ev[name]
            stream = r.get("job_stream", {})
            where = f"evaluate {name} ({stream.get('jobs', '?')} {stream.get('stream', '?')} jobs)"
            add(where, "completion degree", r["completion_degree"])
            add(where, "action length (finished jobs)", r["action_length"])
            add(where, "collisions / job", r["collisions"])
            add(where, "safety overrides / job", r["safety_overrides"])
    if (run_dir / "distill.json").exists():
        d = json.loads((run_dir / "distill.json").read_text())
        for key in ("initial_agreement", "final_agreement"):
            if key in d:
                add(
                    "distill",
                    f"teacher/student {key.replace('_', ' ')} ({d.get('agreement_on', '')})",
                    d[key],
                )
        if "lineage" in d:
            add("distill", "lineage", d["lineage"]["summary"])
        tuned = d.get("snn_finetune")
        if tuned:
            c = tuned["config"]
            where = f"T={c['timesteps']}, k={c['first_layer_scale']:g}, {c['spike_mode']}"
            for key in ("initial_agreement", "final_agreement"):
                add(
                    "SNN-aware fine-tuning",
                    f"teacher/SNN {key.replace('_', ' ')} ({where}, held-out)",
                    tuned[key],
                )
    if (run_dir / "snn.json").exists():
        s = json.loads((run_dir / "snn.json").read_text())
        add(
            "convert",
            f"CR (T={s['timesteps']}, k={s['first_layer_scale']:g}, {s['spike_mode']})",
            s["conversion_rate"],
        )
        if "tied_fraction" in s:
            add("convert", "SNN outputs tied at the top (counted as misses)", s["tied_fraction"])
    if (run_dir / "export" / "export.json").exists():
        e = json.loads((run_dir / "export" / "export.json").read_text())
        add("export", "Speck verdict", e["speck_verdict"])
        energy = e.get("energy", {})
        if isinstance(energy, dict) and "snn_synops" in energy:
            add("export", "ANN MACs / decision", f"{energy['ann_macs']:,.0f}")
            add("export", "SNN synops / decision", f"{energy['snn_synops']:,.0f}")
            for est in energy.get("estimates", []):
                uj = est["estimated_uJ"]
                value = f"{uj[0]:.3g}-{uj[1]:.3g}" if isinstance(uj, list) else f"{uj:.3g}"
                add("export", f"ESTIMATED uJ / decision, {est['model']} ({est['basis']})", value)
        add("export", "CR discretized (8-bit)", e["cr_discretized"])
        if "nir_exact" in e:
            add("export", "NIR round trip exact", e["nir_exact"])
    return "\n".join(lines) + "\n"
