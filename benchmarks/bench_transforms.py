"""Throughput of the training env: RMFSEnv + CollisionAllowance + DistanceShaping + BinaryMapEncoder.

Steps ``N`` batched warehouses with uniform random actions through ``step_and_maybe_reset`` (what
torchrl's collectors call: episodes that run out of collisions are partially reset), adding one
transform at a time, and reports agent-steps per second (``N * A`` per env step). The policy is
not timed. Runs under ``torch.inference_mode`` (collectors run without autograd too) after a
warm-up long enough to reach the steady state, where with random actions and CL=40 some
warehouse exceeds its collision limit on practically every step. Writes a markdown table to
``results/bench_transforms.md``.

The machine is shared: the table reports the load average and, next to the wall clock, the
process CPU time per step (with one thread, what the step costs on a core of its own).

Where the time goes with partial resets: torchrl 0.15 merges the reset output into the running
data with ``TensorDict.where`` over every entry (``torchrl.envs.utils._update_during_reset``),
about 3 ns per value on one core here, and the observation planes are 10.5 M values at N=1024,
A=8. :class:`sdqn_torchrl.envs.RowMergeTransformedEnv` (what ``make_env`` builds) merges only
the rows being reset; its outputs are identical (``tests/envs/test_row_merge.py``). The
``TransformedEnv`` row is kept for comparison.

Run: ``python benchmarks/bench_transforms.py`` (``--help`` for sizes; ``--quick`` for a smoke run).
The issue's bar: >= 300,000 agent-steps/s at N=1024, A=8 on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import torch
import torchrl
from _common import load_average
from torchrl.envs import Compose, TransformedEnv

from sdqn_torchrl.envs import RMFSEnv, RowMergeTransformedEnv
from sdqn_torchrl.transforms import (
    BinaryMapEncoder,
    CollisionAllowance,
    DistanceShaping,
    SafetyFilter,
)

NO_LIMIT = 10**9


def configurations(limit: int) -> list[tuple[str, callable, type]]:
    """(label, transform factory, env class) rows, cumulative up to the full training env."""

    def training(dtype, cl=limit):
        return lambda: Compose(
            CollisionAllowance(cl), DistanceShaping(), BinaryMapEncoder((16, 16), dtype=dtype)
        )

    return [
        ("RMFSEnv", lambda: Compose(), TransformedEnv),
        (
            f"+ CollisionAllowance({limit})",
            lambda: Compose(CollisionAllowance(limit)),
            TransformedEnv,
        ),
        (
            "+ DistanceShaping",
            lambda: Compose(CollisionAllowance(limit), DistanceShaping()),
            TransformedEnv,
        ),
        ("+ BinaryMapEncoder float32", training(torch.float32), TransformedEnv),
        (
            "training env, bool planes, torchrl's reset merge (TransformedEnv)",
            training(torch.bool),
            TransformedEnv,
        ),
        (
            "**training env** (as `make_env`: RowMergeTransformedEnv, bool planes)",
            training(torch.bool),
            RowMergeTransformedEnv,
        ),
        (
            "training env, no collision limit (no resets)",
            training(torch.bool, NO_LIMIT),
            TransformedEnv,
        ),
        (
            "training env float32, no collision limit",
            training(torch.float32, NO_LIMIT),
            TransformedEnv,
        ),
        ("RMFSEnv + SafetyFilter (deployment)", lambda: Compose(SafetyFilter()), TransformedEnv),
    ]


def measure(
    make_transform,
    env_cls,
    num_envs: int,
    num_agvs: int,
    steps: int,
    warmup: int,
    repeats: int,
    seed: int,
) -> dict:
    env = env_cls(
        RMFSEnv(layout="paper", num_agvs=num_agvs, batch_size=[num_envs], seed=seed),
        make_transform(),
    )
    gen = torch.Generator().manual_seed(seed)
    actions = torch.randint(0, 5, (warmup + steps * repeats, num_envs, num_agvs), generator=gen)
    times, cpu_times, resets = [], [], 0
    with torch.inference_mode():
        td = env.reset()
        for i in range(warmup):
            td["agents", "action"] = actions[i]
            _, td = env.step_and_maybe_reset(td)
        k = warmup
        for _ in range(repeats):
            start, cpu = time.perf_counter(), time.process_time()
            for _ in range(steps):
                td["agents", "action"] = actions[k]
                k += 1
                step, td = env.step_and_maybe_reset(td)
                resets += int(step["next", "done"].any())
            times.append((time.perf_counter() - start) / steps)
            cpu_times.append((time.process_time() - cpu) / steps)
    per_step = statistics.median(times)
    return {
        "ms_per_step": per_step * 1e3,
        "agent_steps_per_s": num_envs * num_agvs / per_step,
        "best_agent_steps_per_s": num_envs * num_agvs / min(times),
        "cpu_agent_steps_per_s": num_envs * num_agvs / min(cpu_times),
        "reset_fraction": resets / (steps * repeats),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--num-agvs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=30, help="steps before timing")
    parser.add_argument("--limit", type=int, default=40, help="collision limit CL (paper: 40)")
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="torch intra-op thread counts"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    parser.add_argument("--out", type=Path, default=Path("results/bench_transforms.md"))
    args = parser.parse_args(argv)
    if args.quick:
        args.num_envs, args.steps, args.repeats, args.warmup = 16, 3, 1, 1

    header = (
        "| configuration | ms / env step | agent-steps/s (median) | best | best (CPU time) "
        "| steps with a reset |\n|---|---:|---:|---:|---:|---:|"
    )
    sections = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        load_start = load_average()
        print(f"\ntorch threads={threads}, load average {load_start}\n{header}", flush=True)
        rows = []
        for label, factory, env_cls in configurations(args.limit):
            r = measure(
                factory,
                env_cls,
                args.num_envs,
                args.num_agvs,
                args.steps,
                args.warmup,
                args.repeats,
                args.seed,
            )
            line = (
                f"| {label} | {r['ms_per_step']:.1f} | {r['agent_steps_per_s']:,.0f} | "
                f"{r['best_agent_steps_per_s']:,.0f} | {r['cpu_agent_steps_per_s']:,.0f} | "
                f"{r['reset_fraction']:.0%} |"
            )
            print(line, flush=True)
            rows.append(line)
        sections.append(
            f"## torch threads = {threads}\n\nLoad average {load_start} at the start, {load_average()} "
            f"at the end.\n\n" + header + "\n" + "\n".join(rows) + "\n"
        )

    context = (
        f"N={args.num_envs} warehouses, A={args.num_agvs} AGVs (paper layout), uniform random "
        f"actions, `step_and_maybe_reset` loop under `torch.inference_mode()` (partial resets "
        f"when an env exceeds CL={args.limit}), {args.steps} steps x {args.repeats} repeats after "
        f'{args.warmup} warm-up steps. "best (CPU time)" divides by the process CPU time of the '
        f"fastest repeat instead of the wall clock.\n\n"
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, shared "
        f"with other jobs; torch {torch.__version__}, torchrl {torchrl.__version__}; "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, "
        f"THP_MEM_ALLOC_ENABLE={os.environ.get('THP_MEM_ALLOC_ENABLE', 'unset')}; "
        f"{datetime.datetime.now().isoformat(timespec='minutes')}.\n"
    )
    text = (
        "# Transform throughput (`benchmarks/bench_transforms.py`)\n\n"
        + context
        + "\n"
        + "\n".join(sections)
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"\n{context}\nwritten to {args.out}")


if __name__ == "__main__":
    main()
