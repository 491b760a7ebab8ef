"""PIBT job table: whole jobs on fresh job seeds, per fleet size (issue 12's bar).

Rows: ``PIBTPolicy`` with 1/2/4/8 AGVs on ``paper`` and 16/32 on ``large`` (and more if the
layout has the start cells), and the PIBT shield (``SafetyFilter(fallback="pibt")``) behind a
policy with uniformly random action values, with the age fallback ``K`` (8 AGVs on ``paper``).
Each row runs ``--jobs`` warehouses in one batch, reseeded with ``--seed`` (fresh jobs: every
warehouse draws its own pod order and stations). Columns as ``evaluate_policy`` reports them:
finished jobs, completion degree, action length (sum of busy AGVs' actions until the job is
done, the paper's metric), makespan (env steps), collisions, shield overrides, and the
planner's mean milliseconds per batched step.

Run: ``python benchmarks/pibt_jobs.py`` (``--quick``: 2 jobs, small fleets). Writes
``results/pibt_jobs.md``.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import torch
from _common import load_average
from torchrl.envs import TransformedEnv

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.pibt import PIBTPolicy
from sdqn_torchrl.transforms import SafetyFilter

# NOTES section 7 (PIBT + rules, paper layout): the bar is within 5 %, 8 AGVs <= 4,100
REFERENCE = {1: 3539, 2: 3609, 4: 3747, 8: 4060}


class _Timed(torch.nn.Module):
    """Wraps a policy and accumulates its call time."""

    def __init__(self, policy):
        super().__init__()
        self.policy, self.seconds, self.calls = policy, 0.0, 0

    def forward(self, td):
        start = time.perf_counter()
        out = self.policy(td)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return out


class RandomValues(torch.nn.Module):
    """A stand-in network: uniformly random action values (the shield's worst case)."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        shape = td["agents", "position"].shape[:-1] + (5,)
        values = torch.rand(shape, generator=self.gen)
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


def run_row(layout, num_agvs, jobs, seed, max_steps, shield_k=None) -> dict:
    base = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[jobs], seed=0, max_steps=max_steps)
    if shield_k is None:
        env, policy = base, _Timed(PIBTPolicy(base.layout, seed=seed))
    else:
        shield = SafetyFilter(fallback="pibt", pibt_age_fallback=shield_k, pibt_seed=seed)
        env, policy = TransformedEnv(base, shield), _Timed(RandomValues(seed))
    start = time.perf_counter()
    metrics = evaluate_policy(env, policy, seed=seed, detect_cycles=False, stall_steps=max_steps)
    summary = metrics.summary()
    summary["seconds"] = time.perf_counter() - start
    summary["planner_ms"] = policy.seconds / max(policy.calls, 1) * 1e3
    summary["finished"] = sum(metrics.finished)
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=2026, help="fresh job seed (not validation)")
    parser.add_argument("--paper-agvs", type=int, nargs="*", default=[1, 2, 4, 8])
    parser.add_argument("--large-agvs", type=int, nargs="*", default=[16, 32, 64])
    parser.add_argument("--shield-k", type=int, nargs="*", default=[25])
    parser.add_argument("--max-steps", type=int, default=8000)
    parser.add_argument(
        "--grid",
        action="store_true",
        help="also generated maps: WarehouseLayout.grid(10, 10, stations=6) with 48 AGVs and "
        "grid(21, 21, stations=12) (64x64) with 128 AGVs",
    )
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("results/pibt_jobs.md"))
    args = parser.parse_args(argv)
    if args.quick:
        args.jobs, args.paper_agvs, args.large_agvs, args.shield_k = 2, [2], [16], [25]
    torch.set_num_threads(1)
    load_start = load_average()
    rows = [("paper", a, None) for a in args.paper_agvs]
    starts = len(WarehouseLayout.named("large").start_cells)
    rows += [("large", a, None) for a in args.large_agvs if a <= starts]
    skipped = [a for a in args.large_agvs if a > starts]
    if args.grid:
        rows += [
            (WarehouseLayout.grid(10, 10, stations=6, start_cells=48), 48, None),
            (WarehouseLayout.grid(21, 21, stations=12, start_cells=128), 128, None),
        ]
    rows += [("paper", 8, k) for k in args.shield_k]
    header = (
        "| layout | AGVs | policy | finished | completion | action length | reference | "
        "makespan | collisions | overrides / job | planner ms / step |"
    )
    lines = [header, "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    print(header)
    for layout, a, k in rows:
        s = run_row(layout, a, args.jobs, args.seed, args.max_steps, k)
        name = "PIBTPolicy" if k is None else f"random values + pibt shield, K={k}"
        ref = REFERENCE.get(a) if layout == "paper" and k is None else None
        if not isinstance(layout, str):
            height, width = layout.shape
            layout = f"{layout.name} ({height}x{width}, {layout.num_pods} pods)"
        ref_text = f"{ref:,} ({s['action_length'] / ref - 1:+.1%})" if ref else "-"
        lines.append(
            f"| {layout} | {a} | {name} | {s['finished']}/{s['jobs']} | "
            f"{s['completion_degree']:.3f} | {s['action_length']:,.1f} | {ref_text} | "
            f"{s['makespan']:,.1f} | {s['collisions']:.0f} | {s['safety_overrides']:,.0f} | "
            f"{s['planner_ms']:.2f} |"
        )
        print(lines[-1], flush=True)
    note = (
        f"{args.jobs} fresh jobs per row (one batch, job seed {args.seed}), step cap "
        f"{args.max_steps:,}; action length and makespan are means over finished jobs; "
        "reference = NOTES section 7 (PIBT + rules, Python prototype). Planner ms / step: the "
        "policy call per batched step (for the shield row: the random-values stand-in; the "
        "shield runs inside the env step).\n"
    )
    if skipped:
        note += (
            f"\nNot run: large with {skipped} AGVs (the layout has {starts} start cells; the "
            "fleet-scale branch adds more).\n"
        )
    context = (
        f"\nLoad average {load_start} at the start, {load_average()} at the end; "
        f"{datetime.datetime.now().isoformat(timespec='minutes')}.\n"
    )
    text = (
        "# PIBT jobs (`benchmarks/pibt_jobs.py`)\n\n"
        + f"Command: `python {' '.join(['benchmarks/' + Path(sys.argv[0]).name, *sys.argv[1:]])}`\n\n"
        + note
        + "\n"
        + "\n".join(lines)
        + "\n"
        + context
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"\n{note}{context}written to {args.out}")


if __name__ == "__main__":
    main()
