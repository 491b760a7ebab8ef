"""What evaluation costs on top of the env, and how the planners' step cost grows with the fleet.

**Overhead.** For each row (``layout:agvs``; default 8 AGVs on ``paper`` and 128 on the
generated 64x64 map ``grid64`` of ``planner_job.py``) and each shield of ``--shields``, one
policy (PIBT, :class:`~sdqn_torchrl.modules.pibt.PIBTPolicy`) runs the same jobs (job seed
``--job-seed``, ``--jobs`` warehouses in one batch) in two loops, alternated ``--repeats``
times in one process:

* *bare*: ``td = env.step(policy(td))`` and ``step_mdp``, nothing else;
* *evaluate*: :func:`~sdqn_torchrl.evaluation.evaluate_policy` with its defaults (cycle
  detection on unless the shield keeps state).

Both run the same number of batched steps: the bare loop replays as many policy calls as the
evaluation made (``--steps`` caps the jobs). Per loop the table gives the median milliseconds
per batched step over the repeats and the ratio evaluate / bare.

**Planner scaling.** PIBT and token passing alone on one generated map with room for the largest
fleet (``--scale-layout``, default ``grid128``: 127x127, 7,056 pods, 512 start cells), fleets
of ``--scale-agvs``, ``--scale-steps`` steps from the jobs' start: milliseconds of one batched
planner call and per planned agent, apart for the start window (``--scale-start`` steps, in
which every AGV leaves the start rows at once) and the running steps after it, and the
per-agent cost relative to the smallest fleet.

Timings are wall clock on a machine that may be shared: the load average is printed next to
them; compare within a run.

    python benchmarks/eval_overhead.py --out results/eval_overhead.md
    python benchmarks/eval_overhead.py --rows paper:8 --shields none --scale-agvs  # quick look
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average  # noqa: E402
from planner_job import GENERATED  # noqa: E402

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout  # noqa: E402
from sdqn_torchrl.evaluation import evaluate_policy  # noqa: E402
from sdqn_torchrl.modules.pibt import PIBTPolicy  # noqa: E402
from sdqn_torchrl.modules.planners import make_planner  # noqa: E402
from sdqn_torchrl.transforms import SafetyFilter  # noqa: E402

#: maps of the scaling rows (a fleet needs as many start cells as AGVs)
SCALE_LAYOUTS = {
    **GENERATED,
    # 127x127, 7,056 pods, 24 stations, 512 start cells
    "grid128": lambda: WarehouseLayout.grid(42, 42, stations=24, start_cells=512, name="grid128"),
}


class Counted(TensorDictModuleBase):
    """Counts the calls of a policy (the bare loop replays as many steps as the evaluation)."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.calls = 0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.calls += 1
        return self.policy(tensordict)


def layout_of(name: str) -> WarehouseLayout:
    return SCALE_LAYOUTS[name]() if name in SCALE_LAYOUTS else WarehouseLayout.load(name)


def bare_loop(env: EnvBase, policy: TensorDictModuleBase, steps: int, seed: int) -> float:
    """Seconds of ``steps`` batched ``policy`` + ``env.step`` + ``step_mdp`` calls from a reset."""
    start = time.perf_counter()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        env.set_seed(seed)
        td = env.reset()
        for _ in range(steps):
            td = env.step(policy(td))
            td = step_mdp(td, exclude_action=True)
    return time.perf_counter() - start


def overhead_row(layout: WarehouseLayout, agvs: int, shield: str, args) -> dict:
    env = RMFSEnv(layout, num_agvs=agvs, batch_size=[args.jobs], seed=0, max_steps=args.steps)
    if shield == "pibt":
        env = TransformedEnv(env, SafetyFilter(fallback="pibt"))
    policy = Counted(PIBTPolicy(layout))
    # warm-up: compiled kernels and tables, outside the timed loops
    bare_loop(env, policy, 2, args.job_seed)
    bare_ms, eval_ms, metrics, steps = [], [], None, 0
    for _ in range(args.repeats):
        policy.calls = 0
        start = time.perf_counter()
        metrics = evaluate_policy(env, policy, seed=args.job_seed, threads=1)
        seconds = time.perf_counter() - start
        steps = policy.calls
        eval_ms.append(1e3 * seconds / steps)
        bare_ms.append(1e3 * bare_loop(env, policy, steps, args.job_seed) / steps)
    bare, evaluate = statistics.median(bare_ms), statistics.median(eval_ms)
    return {
        "layout": layout.name,
        "agvs": agvs,
        "shield": shield,
        "jobs": args.jobs,
        "steps": steps,
        "job_steps": max(metrics.steps),
        "finished": sum(metrics.finished),
        "bare_ms": bare,
        "eval_ms": evaluate,
        "ratio": evaluate / bare,
        "legs_per_step": metrics.summary()["legs_per_step"],
        "load": load_average(),
    }


def scale_row(layout: WarehouseLayout, planner: str, agvs: int, args) -> dict:
    env = RMFSEnv(layout, num_agvs=agvs, batch_size=[args.scale_jobs], seed=0, max_steps=10**6)
    policy = make_planner(planner, layout)
    stats = getattr(policy, "stats", None)  # token passing: searches, -, failed ones
    seconds = [0.0, 0.0]  # planner seconds of the start window and of the steps after it
    env_seconds = 0.0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        env.set_seed(args.job_seed)
        td = env.reset()
        td = policy(td)  # the first call (tables, compilation): not timed
        for step in range(args.scale_steps):
            if step:
                tic = time.perf_counter()
                td = policy(td)
                seconds[step >= args.scale_start] += time.perf_counter() - tic
            tic = time.perf_counter()
            td = step_mdp(env.step(td), exclude_action=True)
            env_seconds += time.perf_counter() - tic
    start_ms = 1e3 * seconds[0] / max(args.scale_start - 1, 1)
    running_ms = 1e3 * seconds[1] / max(args.scale_steps - args.scale_start, 1)
    decisions = agvs * args.scale_jobs
    return {
        "planner": planner,
        "layout": layout.name,
        "agvs": agvs,
        "jobs": args.scale_jobs,
        "start_ms": start_ms,
        "running_ms": running_ms,
        "start_us": 1e3 * start_ms / decisions,
        "running_us": 1e3 * running_ms / decisions,
        "env_ms": 1e3 * env_seconds / args.scale_steps,
        "searches": int(stats[0]) if stats is not None else 0,
        "failed_searches": int(stats[2]) if stats is not None else 0,
        "load": load_average(),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", nargs="*", default=["paper:8", "grid64:128"])
    parser.add_argument("--shields", nargs="+", default=["none", "pibt"], choices=["none", "pibt"])
    parser.add_argument("--jobs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=600, help="env steps per job (cap)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--job-seed", type=int, default=2026)
    parser.add_argument("--scale-layout", default="grid128")
    parser.add_argument("--scale-agvs", nargs="*", type=int, default=[64, 128, 256, 512])
    parser.add_argument("--scale-planners", nargs="+", default=["pibt", "token_passing"])
    parser.add_argument("--scale-jobs", type=int, default=2)
    parser.add_argument("--scale-steps", type=int, default=600, help="steps per fleet")
    parser.add_argument(
        "--scale-start", type=int, default=50, help="steps of the start window (timed apart)"
    )
    parser.add_argument("--out", default=None, help="markdown file to write (default: print)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python benchmarks/eval_overhead.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    print(f"load average at start: {load_average()}", flush=True)

    overhead = []
    for row in args.rows:
        name, agvs = row.rsplit(":", 1)
        layout = layout_of(name)
        for shield in args.shields:
            record = overhead_row(layout, int(agvs), shield, args)
            overhead.append(record)
            print(record, flush=True)
    scaling = []
    if args.scale_agvs:
        layout = layout_of(args.scale_layout)
        for planner in args.scale_planners:
            for agvs in args.scale_agvs:
                record = scale_row(layout, planner, agvs, args)
                scaling.append(record)
                print(record, flush=True)

    lines = [
        "# Evaluation overhead and planner scaling",
        "",
        f"Command: `{command.strip()}`.",
        "",
        f"Load average (1, 5, 15 min) at the end: {load_average()} on "
        f"{torch.get_num_threads()} torch thread(s); the machine may be shared, so compare "
        "within a run.",
    ]
    if overhead:
        lines += [
            "",
            "## evaluate_policy against a bare policy + env.step loop",
            "",
            f"PIBT on {args.jobs} jobs per batch (job seed {args.job_seed}), jobs capped at "
            f"{args.steps:,} steps; both loops run the same batched steps, alternated "
            f"{args.repeats} times; medians. Bare = `env.step(policy(td))` + `step_mdp`; "
            "evaluate = `evaluate_policy` (cycle detection on unless the shield keeps state). "
            "Shield `pibt` = `SafetyFilter(fallback='pibt')` inside `env.step` of both loops.",
            "",
            "| layout | AGVs | shield | batched steps | finished | bare ms/step | "
            "evaluate ms/step | ratio | legs/step | load (1, 5, 15 min) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in overhead:
            lines.append(
                f"| {r['layout']} | {r['agvs']} | {r['shield']} | {r['steps']:,} "
                f"| {r['finished']}/{r['jobs']} | {r['bare_ms']:.2f} | {r['eval_ms']:.2f} "
                f"| {r['ratio']:.2f}x | {r['legs_per_step']:.3f} | {r['load']} |"
            )
    if scaling:
        lines += [
            "",
            "## Planner cost per step and per agent",
            "",
            f"Each planner alone on `{args.scale_layout}`, {args.scale_jobs} jobs per batch, "
            f"{args.scale_steps} steps from the jobs' start (job seed {args.job_seed}), the "
            "first call (tables, compilation) not timed. Planner ms = one batched call, over "
            f"the start window (steps 1-{args.scale_start - 1}: every AGV leaves the start rows "
            f"at once) and over the running steps ({args.scale_start}-{args.scale_steps - 1}); "
            "us per agent = planner ms / (jobs x AGVs); relative = per-agent cost / its value "
            "at the smallest fleet; env ms = the env step and `step_mdp`; searches = token "
            "passing's space-time searches per agent and step, failed = the share that found "
            "no plan (the AGV holds its cell and searches again the next step).",
            "",
            "| planner | AGVs | start ms/step | us per agent | relative | running ms/step "
            "| us per agent | relative | env ms/step | searches per agent-step | failed "
            "| load (1, 5, 15 min) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        base = {}
        for r in scaling:
            ref = base.setdefault(r["planner"], r)
            decisions = r["agvs"] * r["jobs"] * args.scale_steps
            searched = (
                f"{r['searches'] / decisions:.3f} | {r['failed_searches'] / r['searches']:.0%}"
                if r["searches"]
                else "- | -"
            )
            lines.append(
                f"| {r['planner']} | {r['agvs']} | {r['start_ms']:.2f} | {r['start_us']:.2f} "
                f"| {r['start_us'] / ref['start_us']:.2f}x | {r['running_ms']:.2f} "
                f"| {r['running_us']:.2f} | {r['running_us'] / ref['running_us']:.2f}x "
                f"| {r['env_ms']:.2f} | {searched} | {r['load']} |"
            )
    text = "\n".join(lines) + "\n"
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
