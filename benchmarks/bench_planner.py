"""Planner cost per batched step next to the env's own step, measured in one run (issue 12).

For each configuration (layout, N warehouses, A AGVs) the script drives ``RMFSEnv`` with
``PIBTPolicy`` and times, step by step and interleaved, (1) the planner call
(``policy(td)``: tensors to numpy, the compiled PIBT kernel, actions back), (2) the env step
(``env.step``), (3) the PIBT shield (``SafetyFilter(fallback="pibt")``'s inverse call on the same
input with random action values) and (4) the env step without the stranding mask
(``mask_stranding=False``, a second env stepped with the same actions: the mask's cost).
Reported: the median wall-clock milliseconds per batched step (robust to the scheduler pauses
of a shared machine) and the mean process-CPU milliseconds, best of ``--repeats`` runs, and the
planner / env ratio of the medians (the issue's bar: planner <= env step at N=64, A=8).

It also measures numba's first-call cost in fresh processes: with an empty cache directory
(compilation) and again with the cache it just wrote (``cache=True``: what every later process
pays).

Run: ``python benchmarks/bench_planner.py`` (``--quick`` for a smoke run). Writes
``results/bench_planner.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from _common import load_average
from torchrl.envs.utils import step_mdp

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules.pibt import PIBTPolicy
from sdqn_torchrl.transforms import SafetyFilter

_FIRST_CALL = """
import time
t0 = time.perf_counter()
from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules.pibt import PIBTPolicy
env = RMFSEnv("paper", num_agvs=8, batch_size=[4], seed=0)
t1 = time.perf_counter()
policy = PIBTPolicy(env.layout)  # compiles/loads the distance-table kernel
policy(env.reset())  # compiles/loads the PIBT kernel
t2 = time.perf_counter()
print(f"{t2 - t1:.3f}")
"""


def first_call_seconds() -> tuple[float, float]:
    """(cold compile, warm cache) seconds of the first PIBTPolicy build + call in new processes."""
    times = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True
            )
            if out.returncode != 0:
                raise RuntimeError(out.stderr)
            times.append(float(out.stdout.strip().splitlines()[-1]))
    return times[0], times[1]


def measure(layout: str, num_envs: int, num_agvs: int, steps: int, repeats: int) -> dict:
    """Best-of-``repeats`` (median wall, mean CPU) ms per step of planner, env, shield and
    unmasked env."""
    env = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[num_envs], seed=0)
    plain = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[num_envs], seed=0, mask_stranding=False)
    policy = PIBTPolicy(env.layout, seed=0)
    shield = SafetyFilter(fallback="pibt", pibt_age_fallback=25, layout=env.layout)
    gen = torch.Generator().manual_seed(0)
    best = {}
    with torch.inference_mode():
        for _ in range(repeats):
            td, td_plain = env.reset(), plain.reset()
            policy(td.clone())  # warm-up: state, kernels, allocator
            wall = {"planner": [], "env": [], "shield": [], "env_unmasked": []}
            cpu = dict.fromkeys(wall, 0.0)
            for _ in range(steps):
                values = torch.rand(num_envs, num_agvs, 5, generator=gen)
                shield_in = td.clone()
                shield_in["agents", "action_value"] = values
                shield_in["agents", "action"] = values.argmax(-1)

                w, c = time.perf_counter(), time.process_time()
                td = policy(td)
                wall["planner"].append(time.perf_counter() - w)
                cpu["planner"] += time.process_time() - c

                w, c = time.perf_counter(), time.process_time()
                shield._inv_call(shield_in)
                wall["shield"].append(time.perf_counter() - w)
                cpu["shield"] += time.process_time() - c

                td_plain["agents", "action"] = td["agents", "action"]
                w, c = time.perf_counter(), time.process_time()
                out = env.step(td)
                wall["env"].append(time.perf_counter() - w)
                cpu["env"] += time.process_time() - c

                w, c = time.perf_counter(), time.process_time()
                out_plain = plain.step(td_plain)
                wall["env_unmasked"].append(time.perf_counter() - w)
                cpu["env_unmasked"] += time.process_time() - c

                td = step_mdp(out, exclude_action=True)
                td_plain = step_mdp(out_plain, exclude_action=True)
            for key in wall:
                entry = (statistics.median(wall[key]) * 1e3, cpu[key] / steps * 1e3)
                if key not in best or entry[0] < best[key][0]:
                    best[key] = entry
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--configs",
        nargs="+",
        default=["paper:64:8", "paper:1:8", "paper:1024:8", "large:64:32"],
        help="layout:N:A",
    )
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("results/bench_planner.md"))
    args = parser.parse_args(argv)
    if args.quick:
        args.configs, args.steps, args.repeats = ["paper:64:8"], 20, 1
    torch.set_num_threads(args.threads)
    load_start = load_average()
    cold, warm = first_call_seconds()
    print(f"first PIBTPolicy build + call: {cold:.2f} s compiling, {warm:.2f} s from the cache")
    header = (
        "| layout | N | A | planner ms (wall / CPU) | env step ms (wall / CPU) | planner / env "
        "(wall, CPU) | shield ms (wall / CPU) | env step without stranding mask ms (wall / CPU) |"
    )
    lines = [header, "|---|---:|---:|---:|---:|---:|---:|---:|"]
    print(header)
    for spec in args.configs:
        layout, n, a = spec.split(":")
        r = measure(layout, int(n), int(a), args.steps, args.repeats)
        lines.append(
            f"| {layout} | {n} | {a} | {r['planner'][0]:.3f} / {r['planner'][1]:.3f} | "
            f"{r['env'][0]:.3f} / {r['env'][1]:.3f} | {r['planner'][0] / r['env'][0]:.2f}, "
            f"{r['planner'][1] / r['env'][1]:.2f} | "
            f"{r['shield'][0]:.3f} / {r['shield'][1]:.3f} | "
            f"{r['env_unmasked'][0]:.3f} / {r['env_unmasked'][1]:.3f} |"
        )
        print(lines[-1], flush=True)
    context = (
        f"Per batched step over {args.steps} steps (wall: median, CPU: mean), best of "
        f"{args.repeats} runs, all parts "
        f"timed interleaved in one process (torch threads = {args.threads}). Planner = "
        "`PIBTPolicy` call (tensors to numpy, numba kernel, actions back); shield = "
        '`SafetyFilter(fallback="pibt", pibt_age_fallback=25)` inverse call with random action '
        "values; the last column steps a second env with `mask_stranding=False` on the same "
        "actions.\n\n"
        f"numba first call (fresh process, `PIBTPolicy` build + first call, paper, A=8): "
        f"**{cold:.2f} s** with an empty cache (compilation), **{warm:.2f} s** with the cache "
        "(`cache=True`, every later process).\n\n"
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, shared "
        f"with other jobs (load average {load_start} at the start, {load_average()} at the end); "
        f"torch {torch.__version__}; {datetime.datetime.now().isoformat(timespec='minutes')}.\n"
    )
    text = (
        "# PIBT planner vs env step (`benchmarks/bench_planner.py`)\n\n"
        + f"Command: `python {' '.join(['benchmarks/' + Path(sys.argv[0]).name, *sys.argv[1:]])}`\n\n"
        + context
        + "\n"
        + "\n".join(lines)
        + "\n"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"\n{context}\nwritten to {args.out}")


if __name__ == "__main__":
    main()
