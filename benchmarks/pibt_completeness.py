"""PIBT completeness on generated maps: random block layouts, random fleets, one job each.

Each layout is ``WarehouseLayout.random_grid(seed, --min-size, --max-size)`` (block shape, aisle
width, block counts, stations drawn from the seed; every start position a start cell); the fleet
is drawn uniformly from one AGV to the start-cell count. A job stops when every pod is back, or
as deadlocked after ``4 * (H + W) + 100`` steps without a goal. Prints one row per layout and a
summary; ``--out`` writes the table as markdown.

Run: ``python benchmarks/pibt_completeness.py --layouts 200`` (sides 16-64; the small-size form
is ``tests/modules/test_pibt_completeness.py``).
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "modules"))
from test_pibt_completeness import run_job  # noqa: E402

from sdqn_torchrl.envs import WarehouseLayout  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=200)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--min-size", type=int, default=16)
    parser.add_argument("--max-size", type=int, default=64)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rng = random.Random(args.first_seed)
    header = "| seed | shape | pods | stations | AGVs | finished | steps | collisions | s |"
    lines = [header, "|---:|---|---:|---:|---:|---|---:|---:|---:|"]
    print(header, flush=True)
    done = 0
    for seed in range(args.first_seed, args.first_seed + args.layouts):
        layout = WarehouseLayout.random_grid(seed, args.min_size, args.max_size)
        agvs = rng.randint(1, len(layout.start_cells))
        start = time.perf_counter()
        finished, steps, collisions = run_job(layout, agvs, seed)
        done += finished and not collisions
        h, w = layout.shape
        lines.append(
            f"| {seed} | {h}x{w} | {layout.num_pods} | {layout.num_stations} | {agvs} | "
            f"{'yes' if finished else 'NO'} | {steps:,} | {collisions} | "
            f"{time.perf_counter() - start:.1f} |"
        )
        print(lines[-1], flush=True)
    summary = f"{done}/{args.layouts} jobs finished without collisions"
    print(summary)
    if args.out is not None:
        command = " ".join(["python benchmarks/pibt_completeness.py", *sys.argv[1:]])
        args.out.write_text(
            f"# PIBT completeness on generated maps\n\nCommand: `{command}`\n\n{summary}.\n\n"
            + "\n".join(lines)
            + "\n"
        )


if __name__ == "__main__":
    main()
