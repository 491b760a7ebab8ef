"""DDQN fine-tuning after DAgger: validation curves and test rows, before vs after, one table.

Reads, for each fine-tuning run directory (``--runs``): ``eval.csv`` (validation jobs: the
first row, at frame 0, is the start network; ``policy_best.pt`` is the best row), ``shields.json``
(``sdqn-eval`` on the test jobs with the default ``source_checkpoint``: the validation-selected
weights) and ``shields_last.json`` (``source_checkpoint=last eval.output_suffix=_last``: the
weights when fine-tuning ended); for each start network (``--before``): its ``shields.json``.
Writes the markdown tables to ``--out`` and the validation curves to ``--out-plot``.

    python benchmarks/finetune_report.py --runs <run> ... --labels "2 AGVs, lr 1e-5" ... \\
        --before <dir> ... --before-labels "2 AGVs" ... --out <md> --out-plot <png>
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

SHIELD_NAMES = {
    "pibt": "PIBT (K=25)",
    "stay": "stay (the paper's filter)",
    "best_safe": "best_safe",
}


def read_eval(run: Path) -> list[dict[str, float]]:
    with (run / "eval.csv").open() as f:
        return [
            {k: float(v) if v not in ("", None) else math.nan for k, v in r.items()}
            for r in csv.DictReader(f)
        ]


def best_row(rows: list[dict[str, float]]) -> dict[str, float]:
    """The row keep-best keeps (training/dqn.py record_evaluation): completion, then shorter."""

    def key(r):
        length = r["action_length"]
        return (r["completion_degree"], -length if length == length else -math.inf)

    best = rows[0]
    for r in rows[1:]:
        if key(r) > key(best):
            best = r
    return best


def shield_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    data = json.loads(path.read_text())["results"]
    return [{"policy": p, "shield": s, **m} for p, by in data.items() for s, m in by.items()]


def _length(value: float) -> str:
    return f"{value:,.1f}" if value == value else "-"


def test_lines(label: str, which: str, rows: list[dict]) -> list[str]:
    out = []
    for r in rows:
        if r["policy"] != "ann":
            continue
        finished = round(r["finished_fraction"] * r["jobs"])
        out.append(
            f"| {label} | {which} (`{r.get('checkpoint', 'policy.pt')}`) | "
            f"{SHIELD_NAMES.get(r['shield'], r['shield'])} | {finished}/{r['jobs']} | "
            f"{100 * r['completion_degree']:.2f}% | {_length(r['action_length'])} | "
            f"{100 * r['override_rate']:.2f}% |"
        )
    return out


def plot(curves: list[tuple[str, list[dict[str, float]]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for label, rows in curves:
        x = [r["frames"] for r in rows]
        length = [r["action_length"] for r in rows]
        line = ax[0].plot(x, length, marker="o", label=label)[0]
        start = length[0]
        ax[1].plot(x, [100 * (v / start - 1) for v in length], marker="o", color=line.get_color())
        # an evaluation that left a validation job unfinished: a cross at the bottom
        missed = [r["frames"] for r in rows if r["finished_fraction"] < 1.0]
        ax[0].plot(missed, [min(length)] * len(missed), "x", color=line.get_color())
    ax[0].set_ylabel("action length (finished validation jobs)")
    ax[1].set_ylabel("action length vs the start (%)")
    ax[1].axhline(0.0, color="grey", lw=0.8)
    for a in ax:
        a.set_xlabel("DDQN fine-tuning frames (0 = the DAgger network)")
    ax[0].legend(fontsize=8)
    fig.suptitle(
        "DDQN + large-margin fine-tuning from the DAgger networks: validation jobs, PIBT shield "
        "(K=25; x = a job left unfinished)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True)
    parser.add_argument("--labels", nargs="+")
    parser.add_argument("--before", nargs="*", default=[])
    parser.add_argument("--before-labels", nargs="*")
    parser.add_argument("--out", required=True)
    parser.add_argument("--out-plot", required=True)
    args = parser.parse_args()
    labels = args.labels or args.runs
    before_labels = args.before_labels or args.before
    lines = [
        "# DDQN fine-tuning after DAgger: validation and test",
        "",
        f"Written by `benchmarks/finetune_report.py` (validation curves: `{Path(args.out_plot).name}`).",
        "",
        "## Validation jobs (`eval.csv`; frame 0 = the DAgger network the run started from)",
        "",
        "| run | evaluations | start: action length | best: frames | best: action length | "
        "last: frames | last: completion | last: action length | worst finished action length |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    curves = []
    for label, run in zip(labels, args.runs):
        rows = read_eval(Path(run))
        curves.append((label, rows))
        best, last, start = best_row(rows), rows[-1], rows[0]
        finished = [r["action_length"] for r in rows if r["finished_fraction"] >= 1.0]
        lines.append(
            f"| {label} | {len(rows)} | {_length(start['action_length'])} | "
            f"{int(best['frames']):,} | {_length(best['action_length'])} | "
            f"{int(last['frames']):,} | {100 * last['completion_degree']:.1f}% | "
            f"{_length(last['action_length'])} | {_length(max(finished, default=math.nan))} |"
        )
    lines += [
        "",
        "Every validation row:",
        "",
        "| run | frames | updates | completion | finished | action length |",
    ]
    lines.append("|---|---|---|---|---|---|")
    for label, rows in curves:
        for r in rows:
            lines.append(
                f"| {label} | {int(r['frames']):,} | {int(r['updates']):,} | "
                f"{100 * r['completion_degree']:.1f}% | {r['finished_fraction'] * r['jobs']:.0f}/"
                f"{r['jobs']:.0f} | {_length(r['action_length'])} |"
            )
    lines += [
        "",
        "## Test jobs (`shields*.json`, ANN rows; override rate = shield overrides per busy agent-step)",
        "",
        "| network | weights | shield | finished | completion | action length | override rate |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, run in zip(before_labels, args.before):
        lines += test_lines(
            label, "before: the DAgger network", shield_rows(Path(run) / "shields.json")
        )
    for label, run in zip(labels, args.runs):
        lines += test_lines(
            label, "after, validation-selected", shield_rows(Path(run) / "shields.json")
        )
        lines += test_lines(label, "after, last", shield_rows(Path(run) / "shields_last.json"))
    Path(args.out).write_text("\n".join(lines) + "\n")
    plot(curves, Path(args.out_plot))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
