"""``sdqn-compare``: learning curves of several training runs (or a multirun sweep) side by side.

Example::

    sdqn-compare multirun/paper_1agv/<date> --out results/cl_sweep
    sdqn-compare runs/cl1 runs/cl40 --labels CL=1 CL=40 --out results/cl_effect
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sdqn_torchrl.plotting import compare_runs, find_runs


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories or multirun sweep directories")
    parser.add_argument("--labels", nargs="+", default=None, help="one label per run")
    parser.add_argument(
        "--out", type=Path, default=None, help="writes <out>.png (curves) and <out>.md (table)"
    )
    parser.add_argument("--smooth", type=int, default=10, help="training-curve smoothing window")
    parser.add_argument(
        "--max-frames", type=float, default=None, help="cut every run at this many frames"
    )
    args = parser.parse_args(argv)
    runs = find_runs(args.runs)
    png = None
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        png = args.out.with_suffix(".png")
    table = compare_runs(runs, args.labels, png, smooth=args.smooth, max_frames=args.max_frames)
    print(table)
    if args.out is not None:
        args.out.with_suffix(".md").write_text(table)
    return table


if __name__ == "__main__":
    main()
