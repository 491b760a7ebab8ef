"""Throughput of ``RMFSEnv.rollout`` with random actions (issue 2's benchmark).

Runs ``env.rollout(steps, break_when_any_done=False)`` (uniform random actions from the action
spec, outputs stacked as in any torchrl rollout) under ``torch.inference_mode`` (collectors run
without autograd too) for batch sizes x AGV counts on the paper and the large layout, and reports
agent-steps per second (``N * A`` per env step, best of ``--repeats`` runs) and milliseconds per
env step. Only the steps are timed: the env is built and reset before the clock starts.

The machine is shared: next to the wall-clock numbers the script reports the load average and
the process CPU time per step (a single-thread run's CPU time is what the step costs on a core
of its own). A second table measures torchrl's own per-step cost with an env that has
``RMFSEnv``'s specs and does no work, the ceiling for any env with these keys.

Run: ``python benchmarks/bench_env.py`` (``--help`` for sizes; ``--quick`` for a smoke run).
The issue's bar: >= 1,000,000 agent-steps/s at N=1024, A=8 on the paper layout on 2 CPU cores,
and under ~1 ms per step at N=1. Writes ``results/bench_env.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import torch
import torchrl
from _common import load_average
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout


class NoWorkEnv(EnvBase):
    """An env with the specs of ``like`` whose steps return one precomputed tensordict.

    Everything ``rollout`` spends on it is torchrl's per-step overhead (spec sampling, done
    completion, ``step_mdp``, stacking) for RMFSEnv's keys.
    """

    batch_locked = True

    def __init__(self, like: RMFSEnv) -> None:
        super().__init__(device=like.device, batch_size=like.batch_size)
        self.full_observation_spec = like.full_observation_spec.clone()
        self.full_action_spec = like.full_action_spec.clone()
        self.full_reward_spec = like.full_reward_spec.clone()
        self.full_done_spec = like.full_done_spec.clone()
        out = like.reset()
        out.update(like.full_reward_spec.zero())
        self._out = out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return self._out.exclude(("agents", "reward"))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._out.copy()

    def _set_seed(self, seed: int | None) -> None:
        pass


def steps_for(num_envs: int, num_agvs: int, budget: int) -> int:
    """Steps per timed rollout: about ``budget`` agent-steps, between 20 and 300 steps."""
    return max(20, min(300, budget // (num_envs * num_agvs)))


def measure(env: EnvBase, steps: int, repeats: int) -> dict:
    """Best wall and CPU time per step over ``repeats`` rollouts of ``steps`` steps."""
    best_wall = best_cpu = float("inf")
    with torch.inference_mode():
        env.rollout(3, break_when_any_done=False)  # warm-up (allocator, caches)
        for _ in range(repeats):
            td = env.reset()
            wall, cpu = time.perf_counter(), time.process_time()
            env.rollout(steps, break_when_any_done=False, tensordict=td, auto_reset=False)
            best_wall = min(best_wall, (time.perf_counter() - wall) / steps)
            best_cpu = min(best_cpu, (time.process_time() - cpu) / steps)
    return {"wall": best_wall, "cpu": best_cpu}


def tables(args) -> str:
    """The markdown sections for the current torch thread count."""
    load_start = load_average()
    columns = [(layout, a) for layout in args.layouts for a in args.agvs]
    header = "| N | " + " | ".join(f"{layout} A={a}" for layout, a in columns) + " |"
    lines = [header, "|---:|" + "---:|" * len(columns)]
    print(f"\ntorch threads={torch.get_num_threads()}, load average {load_start}\n{header}")
    details = []
    for n in args.sizes:
        cells = []
        for layout, a in columns:
            starts = len(WarehouseLayout.load(layout).start_cells)
            if a > starts:
                cells.append(f"n/a ({starts} start cells)")
                continue
            env = RMFSEnv(layout, num_agvs=a, batch_size=[n], seed=args.seed)
            steps = steps_for(n, a, args.budget)
            r = measure(env, steps, args.repeats)
            cells.append(f"{n * a / r['wall']:,.0f}")
            details.append(
                f"| {layout} | {a} | {n} | {steps} | {r['wall'] * 1e3:.3f} | "
                f"{r['cpu'] * 1e3:.3f} | {n * a / r['wall']:,.0f} | {n * a / r['cpu']:,.0f} |"
            )
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)

    # unbatched env (batch_size=()), the N=1 latency bar, and torchrl's own per-step cost
    floor = [
        "| env | batch | A | ms / step (wall) | ms / step (CPU) | agent-steps/s (wall) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for a in (1, 8):
        for batch in ((), (1,), (1024,)):
            n = batch[0] if batch else 1
            steps = steps_for(n, a, args.budget)
            for label, env in (
                ("RMFSEnv", RMFSEnv("paper", num_agvs=a, batch_size=batch, seed=args.seed)),
                (
                    "no-work env, same specs",
                    NoWorkEnv(RMFSEnv("paper", num_agvs=a, batch_size=batch, seed=args.seed)),
                ),
            ):
                r = measure(env, steps, args.repeats)
                floor.append(
                    f"| {label} | {list(batch)} | {a} | {r['wall'] * 1e3:.3f} | "
                    f"{r['cpu'] * 1e3:.3f} | {n * a / r['wall']:,.0f} |"
                )
                print(floor[-1], flush=True)
    return (
        f"## torch threads = {torch.get_num_threads()}\n\n"
        f"Load average {load_start} at the start, {load_average()} at the end.\n\n"
        "### Agent-steps per second (wall clock)\n\n"
        + "\n".join(lines)
        + "\n\n### Per configuration\n\n"
        + "| layout | A | N | steps | ms / step (wall) | ms / step (CPU) | agent-steps/s (wall) "
        + "| agent-steps/s (CPU) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n"
        + "\n".join(details)
        + "\n\n### Small batches and torchrl's own per-step cost (paper layout)\n\n"
        + "\n".join(floor)
        + "\n"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--agvs", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--layouts", nargs="+", default=["paper", "large"])
    parser.add_argument("--budget", type=int, default=500_000, help="agent-steps per run")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[2, 1], help="torch intra-op thread counts"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    parser.add_argument("--out", type=Path, default=Path("results/bench_env.md"))
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.agvs, args.budget, args.repeats = [1, 16], [1, 8], 2_000, 1

    sections = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        sections.append(tables(args))
    context = (
        f"`env.rollout(steps, break_when_any_done=False)` with uniform random actions, under "
        f"`torch.inference_mode()`, best of {args.repeats} runs of about {args.budget:,} "
        f'agent-steps (20 to 300 steps) after a warm-up. "CPU" columns divide by the process '
        f"CPU time instead of the wall clock.\n\n"
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, shared "
        f"with other jobs; torch {torch.__version__}, torchrl {torchrl.__version__}; "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}; "
        f"{datetime.datetime.now().isoformat(timespec='minutes')}.\n"
    )
    text = "# RMFSEnv rollout throughput (`benchmarks/bench_env.py`)\n\n" + context + "\n"
    text += "\n".join(sections)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"\n{context}\nwritten to {args.out}")


if __name__ == "__main__":
    main()
