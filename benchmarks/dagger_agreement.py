"""Held-out agreement with the teacher per DAgger round, from guided runs' CSV logs.

Each round's fresh states are scored before the network trains on them (training/guided.py), so
these are held-out numbers on the learner's own (shielded) state distribution.

    python benchmarks/dagger_agreement.py --runs <run> <run> --labels "5 planes" "9 planes" --out <md>
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

KEYS = ("dagger_exact", "dagger_set", "dagger_stay_rate")


def read(run: Path) -> dict[int, dict[str, float]]:
    rows: dict[int, dict[str, float]] = {}
    for key in KEYS:
        files = list(run.glob(f"logs/*/scalars/train/{key}.csv"))
        if not files:
            continue
        with files[0].open() as f:
            for frames, value in csv.reader(f):
                rows.setdefault(int(frames), {})[key] = float(value)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True)
    parser.add_argument("--labels", nargs="+")
    parser.add_argument("--last", type=int, default=3, help="rounds averaged at the end")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    labels = args.labels or args.runs
    lines = [
        "| run | round (frames) | exact (= PIBT's action) | set (in PIBT's equal set) | stay rate |",
        "|---|---|---|---|---|",
    ]
    summary = [
        f"| run | mean of the last {args.last} rounds: exact | set | stay rate | rounds |",
        "|---|---|---|---|---|",
    ]
    for label, run in zip(labels, args.runs):
        rows = read(Path(run))
        for frames in sorted(rows):
            r = rows[frames]
            lines.append(
                f"| {label} | {frames:,} | {100 * r.get('dagger_exact', float('nan')):.1f}% | "
                f"{100 * r.get('dagger_set', float('nan')):.1f}% | "
                f"{100 * r.get('dagger_stay_rate', float('nan')):.1f}% |"
            )
        tail = [rows[f] for f in sorted(rows)[-args.last :]]
        if tail:
            mean = {k: sum(t[k] for t in tail) / len(tail) for k in KEYS}
            summary.append(
                f"| {label} | {100 * mean['dagger_exact']:.1f}% | {100 * mean['dagger_set']:.1f}% | "
                f"{100 * mean['dagger_stay_rate']:.1f}% | {len(rows)} |"
            )
    text = "\n".join(summary) + "\n\n" + "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
