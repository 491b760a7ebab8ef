"""A teacher's own actions behind the PIBT shield: does the shield keep a plan that is already good?

For each planner usable as a teacher (``pibt``, ``token_passing``, ``token_passing_zones``:
token passing planning with the shield's dead-end-zone rule, ``shortest_path``), on the same
fresh jobs (one env batch, job seed ``--job-seed``), rows:

* the teacher alone (no shield);
* the teacher's own actions as the top preference behind ``SafetyFilter(fallback="pibt")`` in
  its default minimal-intervention mode (what a perfect imitator of the teacher gets);
* the same with ``pibt_strict_zones=False`` (a collision-free proposal may fill a dead-end zone)
  and with ``pibt_strict_zones="after_stall"`` (trusted until an agent of the env stalls);
* for reference, the same behind the previous behaviour (``pibt_mode="replan"``: PIBT plans every
  step, with the age fallback ``--old-age``), unless ``--no-old``.

``random`` (uniform random action values, shielded rows only) checks that the shield alone still
finishes every job. The teacher runs in closed loop: it sees the states the shielded fleet reaches (token passing
replans a warehouse whose AGV left its plan). Columns: finished jobs, completion degree, action
length (sum of busy AGVs' actions until the job is done, ``evaluation.py``'s ``action_length``,
mean over finished jobs), makespan, and the override rate: changed next cells (the shield's
``safety_overrides``) over busy agent-steps, all jobs.

    python benchmarks/teacher_behind_shield.py --agvs 8 --jobs 3 --out results/teacher_behind_shield.md
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import torch
from _common import load_average
from torchrl.envs import TransformedEnv

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.planners import make_planner
from sdqn_torchrl.transforms import SafetyFilter

TEACHERS = ("pibt", "token_passing", "token_passing_zones", "shortest_path", "random")


class RandomPreferences(torch.nn.Module):
    """Uniform random action values (a seeded stream): the weakest "teacher", no plan at all."""

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        values = torch.rand(td["agents", "position"].shape[:-1] + (5,), generator=self.gen)
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


def cpu_model() -> str:
    """``lscpu``'s model name, or ``"n/a"``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "n/a"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "n/a"


def run_row(args, teacher: str, agvs: int, shield: dict | None) -> dict:
    """One row: the teacher on ``args.jobs`` fresh jobs, behind ``SafetyFilter(**shield)``."""
    env = RMFSEnv("paper", num_agvs=agvs, batch_size=[args.jobs], seed=0, max_steps=args.max_steps)
    if shield is not None:
        env = TransformedEnv(env, SafetyFilter(fallback="pibt", pibt_seed=0, **shield))
    # no action values: the shield ranks the teacher's action first, then distance-to-go
    layout = env.layout if shield is None else env.base_env.layout
    policy = RandomPreferences(0) if teacher == "random" else make_planner(teacher, layout)
    start = time.perf_counter()
    m = evaluate_policy(
        env,
        policy,
        detect_cycles=False,
        stall_steps=args.stall_steps,
        seed=args.job_seed,
        max_agent_actions=args.max_agent_actions,
    )
    s = m.summary()
    busy_steps = sum(m.agent_actions)
    return {
        "finished": sum(m.finished),
        "jobs": s["jobs"],
        "completion": s["completion_degree"],
        "action_length": s["action_length"],
        "makespan": s["makespan"],
        "collisions": sum(m.collisions),
        "override_rate": sum(m.safety_overrides) / busy_steps if shield is not None else 0.0,
        "seconds": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--teachers", nargs="+", default=list(TEACHERS), choices=TEACHERS)
    parser.add_argument("--agvs", nargs="+", type=int, default=[8])
    parser.add_argument("--jobs", type=int, default=3)
    parser.add_argument("--job-seed", type=int, default=2026)
    parser.add_argument("--stall", type=int, default=16, help="the shield's pibt_stall_fallback")
    parser.add_argument("--old-age", type=int, default=25, help="the old mode's age fallback")
    parser.add_argument("--no-old", action="store_true", help="skip the old-mode rows")
    parser.add_argument("--max-agent-actions", type=int, default=18_000)
    parser.add_argument("--max-steps", type=int, default=18_000)
    parser.add_argument("--stall-steps", type=int, default=1_500)
    parser.add_argument("--out", default="results/teacher_behind_shield.md")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python benchmarks/teacher_behind_shield.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    variants = [
        ("alone", None),
        ("behind shield (minimal)", {"pibt_stall_fallback": args.stall}),
        (
            "behind shield (minimal, zones for PIBT only)",
            {"pibt_stall_fallback": args.stall, "pibt_strict_zones": False},
        ),
        (
            "behind shield (minimal, zones after a stall)",
            {"pibt_stall_fallback": args.stall, "pibt_strict_zones": "after_stall"},
        ),
    ]
    if not args.no_old:
        old = {"pibt_mode": "replan", "pibt_age_fallback": args.old_age}
        old["pibt_stall_fallback"] = None
        variants.append((f"behind shield (old: replan, age {args.old_age})", old))

    def num(value: float, digits: int = 0) -> str:
        return "-" if math.isnan(value) else f"{value:,.{digits}f}"

    rows = []
    for agvs in args.agvs:
        for teacher in args.teachers:
            alone = None
            for label, shield in variants:
                if teacher == "random" and shield is None:
                    continue  # random moves without a shield collide: no reference row
                r = run_row(args, teacher, agvs, shield)
                if shield is None:
                    alone = r["action_length"]
                vs = r["action_length"] / alone - 1 if alone and not math.isnan(alone) else math.nan
                rows.append(
                    f"| {agvs} | {teacher} | {label} | {r['finished']}/{r['jobs']} "
                    f"| {100 * r['completion']:.1f}% | {num(r['action_length'])} "
                    f"| {'-' if math.isnan(vs) else f'{100 * vs:+.1f}%'} | {num(r['makespan'])} "
                    f"| {100 * r['override_rate']:.2f}% | {r['collisions']} "
                    f"| {r['seconds']:.0f} |"
                )
                print(rows[-1], flush=True)

    lines = [
        "# A teacher's own actions behind the PIBT shield",
        "",
        f"Command: `{command.strip()}`",
        "",
        f"CPU: {cpu_model()}; load average (1/5/15 min) at the end: {load_average()}.",
        "",
        f"{args.jobs} fresh jobs per row on `paper`, the same jobs for every row (job seed "
        f"{args.job_seed}). Action length = sum of busy AGVs' actions until the job is done "
        "(mean over finished jobs); 'vs alone' compares with the teacher's own row. Override "
        "rate = the shield's changed next cells / busy agent-steps (all jobs). Minimal mode: "
        f"`SafetyFilter(fallback='pibt', pibt_stall_fallback={args.stall})`. Caps: "
        f"{args.max_agent_actions:,} busy-AGV actions, {args.stall_steps:,} steps without a goal.",
        "",
        "| AGVs | teacher | row | finished | completion | action length | vs alone | makespan "
        "| override rate | collisions | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
