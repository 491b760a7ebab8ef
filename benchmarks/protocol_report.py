"""Summary tables of a run measured under the evaluation protocol (issue 11).

Reads a run directory's artefacts (``trajectories/dataset.json``, ``snn.json``,
``conversion<suffix>.csv``, ``evaluation<suffix>.json`` files, ``distill.json`` or the
student's recorded lineage) and writes one markdown file: the held-out split and its overlap
with the training split, the conversion rate with its tied / silent fractions, the test-job
rows of every evaluation file, and Table II.

Run: ``python benchmarks/protocol_report.py --run runs/protocol_v8 --table2 _table2_multi
_table2_single --out results/protocol_1agv/summary.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path


def _pct(x: float, digits: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.{digits}f}"


def _filter(r: dict) -> str:
    if not r.get("safety_filter"):
        return "none"
    fallback = r.get("safety_fallback") or "stay"
    return "stop (the paper's)" if fallback == "stay" else fallback


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument(
        "--table2", nargs="*", default=[""], help="output_suffix(es) of the Table II convert runs"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    run = args.run
    lines = [f"# Protocol summary of `{run.name}` (`benchmarks/protocol_report.py`)", ""]

    meta = json.loads((run / "trajectories" / "dataset.json").read_text())
    split = meta["split"]
    lines += [
        "## Held-out states (by-episode split, `dataset.json`)",
        "",
        f"Collection: {meta['num_states']:,} states, `collect.seed={meta['seed']}` (job stream "
        f"`collect`, env seed {meta['job_stream']['env_seed']}), epsilon {meta['epsilon']}. "
        f"{split['episodes']} episodes; held out {len(split['heldout_episodes'])} whole episodes "
        f"= {split['heldout_states']:,} states (fraction {split['heldout_fraction']}, split seed "
        f"{split['split_seed']}, dedup {split['dedup']}); training side {split['train_states']:,}.",
        "",
        f"Held-out states that also occur bit-identically in the training split: "
        f"**{split['heldout_in_train']:,} ({_pct(split['heldout_in_train_fraction'])}%)**; "
        f"distinct held-out states: {split['heldout_distinct']:,}.",
        "",
    ]

    snn_file = run / "snn.json"
    if snn_file.exists():
        s = json.loads(snn_file.read_text())
        lines += [
            "## Conversion rate (`snn.json`)",
            "",
            f"T={s['timesteps']}, k={s['first_layer_scale']:g}, {s['spike_mode']}-spike, "
            f"{s['readout']} readout, on {s['states']:,} held-out states: **CR "
            f"{_pct(s['conversion_rate'], 3)}%**; SNN outputs tied at the top (counted as misses) "
            f"{_pct(s.get('tied_fraction'), 3)}%, silent {_pct(s.get('silent_fraction'), 3)}%.",
            "",
        ]

    evals = sorted(run.glob("evaluation*.json"))
    rows = []
    for path in evals:
        for name, r in json.loads(path.read_text()).items():
            stream = r.get("job_stream", {})
            rows.append(
                f"| `{path.name}` | {name} | {stream.get('stream', '?')} ({stream.get('jobs', '?')} "
                f"jobs, test_seed {stream.get('test_seed', '?')}) | "
                f"{_filter(r)} | "
                f"{_pct(r['completion_degree'])}% | {round(r['finished_fraction'] * r['jobs'])}/{r['jobs']} | "
                f"{r['action_length']:.1f} | {r['collisions']:.2f} | {r['safety_overrides']:.2f} |"
            )
    if rows:
        lines += [
            "## Job metrics on the test jobs",
            "",
            "| file | policy | jobs | safety filter | completion | finished | action length "
            "(finished jobs) | collisions / job | filter overrides / job |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
        ]

    data = []
    for suffix in args.table2:
        table = run / f"conversion{suffix}.csv"
        if table.exists():
            with table.open() as f:
                data += list(csv.DictReader(f))
    if data:
        scale = [r for r in data if r["sweep"] == "scale"]
        ks = sorted({float(r["k"]) for r in scale})
        n = scale[0]["states"] if scale else "?"
        lines += [
            f"## Table II (CR %, T=4, first {n} held-out states; tied % in parentheses; "
            + ", ".join(f"`conversion{x}.csv`" for x in args.table2)
            + ")",
            "",
            "| network | spike mode | " + " | ".join(f"k={k:g}" for k in ks) + " |",
            "|---|---|" + "---|" * len(ks),
        ]
        for net in ("raw", "distilled"):
            for mode in ("multi", "single"):
                cells = [r for r in scale if r["network"] == net and r["spike_mode"] == mode]
                if cells:
                    lines.append(
                        f"| {net} | {mode} | "
                        + " | ".join(
                            f"{_pct(float(r['cr']))} ({_pct(float(r['tied_fraction']), 1)})"
                            for r in cells
                        )
                        + " |"
                    )
        times = [r for r in data if r["sweep"] == "timesteps"]
        if times:
            ts = sorted({int(r["timesteps"]) for r in times})
            lines += [
                "",
                f"CR (%) against T (k=7, multi-spike, {times[0]['states']} states; tied %):",
                "",
                "| network | " + " | ".join(f"T={t}" for t in ts) + " |",
                "|---|" + "---|" * len(ts),
            ]
            for net in ("raw", "distilled"):
                cells = [r for r in times if r["network"] == net]
                if cells:
                    lines.append(
                        f"| {net} | "
                        + " | ".join(
                            f"{_pct(float(r['cr']))} ({_pct(float(r['tied_fraction']), 1)})"
                            for r in cells
                        )
                        + " |"
                    )
        lines.append("")
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
