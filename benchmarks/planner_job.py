"""The planner table: shortest_path, pibt and token_passing on whole jobs, 1 to 64 AGVs.

Rows: 1/2/4/8 AGVs on ``paper`` (16x16, 100 pods), 16/32/64 AGVs on ``large`` (32x32, 400
pods); every planner runs the same fresh jobs of a row (one env batch, job seed ``--job-seed``,
not a training or evaluation seed). Per row: completion degree, finished jobs, action length
(sum of busy AGVs' actions, the paper's metric), makespan, moves, collisions (means over
finished jobs where marked), and planner milliseconds per batched step (all jobs of the row in
one call) next to the rest of the step (env + bookkeeping) measured in the same run.

Caps: on ``paper`` a job stops at 18,000 busy-AGV actions (``eval.max_agent_actions``, the
paper's cap); on other maps at ``--large-max-steps`` env steps (64 AGVs need ~30,000 actions);
every job also stops after ``--stall-steps`` steps without a goal. A planner that is not
installed (e.g. ``pibt`` before its branch is merged) is skipped with a note.

    python benchmarks/planner_job.py                      # writes results/planner_job.md + .csv
    python benchmarks/planner_job.py --planners token_passing --rows paper:8 large:64
    python benchmarks/planner_job.py --planners pibt token_passing --rows grid64:128 \
        --out results/planner_job_grid64.md          # a generated 64x64 map, 128 AGVs
"""

from __future__ import annotations

import argparse
import csv
import importlib
import math
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy

PLANNERS = {
    "shortest_path": ("sdqn_torchrl.modules.planners", "ShortestPathPolicy"),
    "pibt": ("sdqn_torchrl.modules.pibt", "PIBTPolicy"),
    "token_passing": ("sdqn_torchrl.modules.token_passing", "TokenPassingPolicy"),
}
ROWS = ["paper:1", "paper:2", "paper:4", "paper:8", "large:16", "large:32", "large:64"]
#: generated maps usable in --rows next to the shipped layout names
GENERATED = {
    # 64x64, 1,764 pods, 12 stations, 128 start cells
    "grid64": lambda: WarehouseLayout.grid(21, 21, stations=12, start_cells=128, name="grid64"),
}


class Timed(TensorDictModuleBase):
    """Times every call of a policy (the first call, which may compile or allocate, excluded)."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.calls, self.seconds, self.first_call = 0, 0.0, 0.0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        start = time.perf_counter()
        out = self.policy(tensordict)
        if self.calls:
            self.seconds += time.perf_counter() - start
        else:
            self.first_call = time.perf_counter() - start
        self.calls += 1
        return out


def load_planner(name: str):
    module, cls = PLANNERS[name]
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as err:
        print(f"note: planner {name!r} skipped ({module}.{cls} unavailable: {err})", flush=True)
        return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--planners", nargs="+", default=list(PLANNERS), choices=list(PLANNERS))
    parser.add_argument("--rows", nargs="+", default=ROWS, help="layout:agvs entries")
    parser.add_argument("--jobs", type=int, default=10)
    parser.add_argument("--job-seed", type=int, default=2026)
    parser.add_argument("--max-agent-actions", type=int, default=18_000, help="paper rows")
    parser.add_argument("--paper-max-steps", type=int, default=18_000)
    parser.add_argument("--large-max-steps", type=int, default=5_000)
    parser.add_argument("--stall-steps", type=int, default=1_500)
    parser.add_argument(
        "--seconds-per-step", type=float, default=1.0, help="step length for pods per hour"
    )
    parser.add_argument("--out", default="results/planner_job.md")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python benchmarks/planner_job.py " + " ".join(sys.argv[1:] if argv is None else argv)

    results = []
    for name in args.planners:
        cls = load_planner(name)
        if cls is None:
            continue
        for row in args.rows:
            layout, agvs = row.rsplit(":", 1)
            agvs = int(agvs)
            paper_like = layout == "paper"
            max_steps = args.paper_max_steps if paper_like else args.large_max_steps
            env = RMFSEnv(
                GENERATED[layout]() if layout in GENERATED else layout,
                num_agvs=agvs,
                batch_size=[args.jobs],
                seed=0,
                max_steps=max_steps,
            )
            policy = Timed(cls(env.layout))
            start = time.perf_counter()
            m = evaluate_policy(
                env,
                policy,
                detect_cycles=False,
                stall_steps=args.stall_steps,
                seed=args.job_seed,
                max_agent_actions=args.max_agent_actions if paper_like else None,
                seconds_per_step=args.seconds_per_step,
            )
            total = time.perf_counter() - start
            s = m.summary()
            steps = max(m.steps)
            planner_ms = 1e3 * policy.seconds / max(policy.calls - 1, 1)
            rest_ms = 1e3 * (total - policy.seconds - policy.first_call) / max(steps, 1)
            record = {
                "planner": name,
                "layout": layout,
                "agvs": agvs,
                "jobs": s["jobs"],
                "completion_degree": s["completion_degree"],
                "finished": sum(m.finished),
                "action_length": s["action_length"],
                "makespan": s["makespan"],
                "moves": s["moves"],
                "collisions": sum(m.collisions),
                "capped": sum(m.capped),
                "stuck": sum(m.stuck),
                "legs_per_step": s["legs_per_step"],
                "pods_per_hour": s["pods_per_hour"],
                "planner_ms_per_step": planner_ms,
                "planner_us_per_agent": 1e3 * planner_ms / (agvs * args.jobs),
                "rest_ms_per_step": rest_ms,
                "wall_clock_s": total,
            }
            results.append(record)
            print({k: round(v, 3) if isinstance(v, float) else v for k, v in record.items()})
            print(flush=True)

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(results[0]))
        writer.writeheader()
        writer.writerows(results)

    def num(value: float, digits: int = 0) -> str:
        return "-" if math.isnan(value) else f"{value:,.{digits}f}"

    lines = [
        "# Planners on whole jobs (random stations, fresh job seeds)",
        "",
        f"Command: `{command.strip()}` (also written: `{out.with_suffix('.csv').name}`).",
        "",
        f"{args.jobs} jobs per row, the same jobs for every planner (job seed {args.job_seed}). "
        "Action length = sum of the actions (waits included) of AGVs that have a task, until "
        "the job is done (the paper's metric); action length, makespan and moves are means "
        "over finished jobs. Caps: `paper` jobs stop at "
        f"{args.max_agent_actions:,} busy-AGV actions, jobs on other maps at "
        f"{args.large_max_steps:,} env steps; any job after {args.stall_steps:,} steps without a "
        "goal. Legs/step = legs (pick up, deliver, return) finished per env step, pods/h = "
        f"pods returned per hour at {args.seconds_per_step:g} s per step (means over jobs). "
        "Planner ms = one call for the whole row's batch of jobs (first call excluded), "
        "us/agent = per planned agent (jobs x AGVs); "
        "rest ms = the env step and the evaluation's bookkeeping, same run. Timings on a shared "
        "2-core machine (other jobs running): compare within a run.",
        "",
        "| planner | layout | AGVs | completion | finished | action length | makespan | moves | "
        "collisions | legs/step | pods/h | planner ms/step | us/agent | rest ms/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['planner']} | {r['layout']} | {r['agvs']} | {100 * r['completion_degree']:.2f}% "
            f"| {r['finished']}/{r['jobs']} | {num(r['action_length'])} | {num(r['makespan'])} "
            f"| {num(r['moves'])} | {r['collisions']} | {num(r['legs_per_step'], 3)} "
            f"| {num(r['pods_per_hour'], 1)} | {r['planner_ms_per_step']:.2f} "
            f"| {r['planner_us_per_agent']:.2f} | {r['rest_ms_per_step']:.2f} |"
        )
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
