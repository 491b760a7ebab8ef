"""Which preference order behind the PIBT shield: a network's values, or distance first?

On a run's *validation* jobs (the jobs every selection decision is made on), for each network:
the network behind ``SafetyFilter(fallback="pibt")`` in minimal mode with its candidates ordered
by its action values (``pibt_preference="values"``) and by distance first with the values
breaking ties (``"distance_first"``), and PIBT alone over ``--pibt-seeds`` seeds on the same
jobs. The run's ``config.json`` gives the env, encoder and validation stream; ``--jobs``
replaces ``eval.jobs``.

Usage::

    python benchmarks/preference_order.py \
        --net "8 AGVs, shielded DDQN=results/shielded_rl/from_scratch_8agv" \
        --net "8 AGVs, DAgger (PIBT student)=results/shielded_rl/from_scratch_8agv:results/fleet_8agv/policy.pt" \
        --jobs 10 --out results/shielded_rl/preference_order.md

``--net LABEL=RUN[:POLICY]``: the run directory whose config is used, and optionally another
policy file with the same observation planes (default: the run's ``policy_best.pt``).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average, results_header, validation_row  # noqa: E402

ORDERS = ("values", "distance_first")


def evaluate(cfg, policy, shield: dict | None) -> dict:
    """``policy`` on the validation jobs, behind ``SafetyFilter(fallback="pibt", **shield)``."""
    from sdqn_torchrl.training.env_factory import make_eval_env
    from sdqn_torchrl.training.guided import add_shield

    env = make_eval_env(cfg, safety_filter=False)
    if shield is not None:
        env = add_shield(env, "pibt", **shield)
    return validation_row(cfg, policy, env=env, shielded=shield is not None)


def main(argv: list[str] | None = None) -> None:
    from omegaconf import OmegaConf

    from sdqn_torchrl.modules.planners import make_planner
    from sdqn_torchrl.training.dqn import make_qvalue_actor
    from sdqn_torchrl.training.guided import shield_kwargs
    from sdqn_torchrl.training.policy_files import load_qnet

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--net", action="append", required=True, metavar="LABEL=RUN[:POLICY]")
    parser.add_argument("--jobs", type=int, default=10)
    parser.add_argument("--pibt-seeds", type=int, default=5)
    parser.add_argument("--shield-seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python benchmarks/preference_order.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    start, before = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), load_average()
    lines = [
        "| network | validation jobs | PIBT alone, mean of seeds (range) | order | finished "
        "| action length | vs PIBT mean | override rate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    pibt_cache: dict[tuple, tuple[float, float, float, str]] = {}
    for item in args.net:
        label, sep, spec = item.partition("=")
        if not sep:
            raise SystemExit(f"--net takes LABEL=RUN[:POLICY], got {item!r}")
        run, _, policy_file = spec.partition(":")
        cfg = OmegaConf.create(json.loads((Path(run) / "config.json").read_text()))
        cfg.eval.jobs = args.jobs
        cfg.eval.pibt_age_fallback = None
        cfg.eval.pibt_mode = "minimal"
        key = (int(cfg.env.num_agvs), int(cfg.eval.validation_seed), args.jobs)
        if key not in pibt_cache:
            layout = cfg.env.layout
            rows = [
                evaluate(cfg, make_planner("pibt", layout, seed=s), None)
                for s in range(args.pibt_seeds)
            ]
            full = [r["action_length"] for r in rows if r["finished"] == r["jobs"]]
            partial = [str(s) for s, r in enumerate(rows) if r["finished"] != r["jobs"]]
            pibt_cache[key] = (
                sum(full) / len(full),
                min(full),
                max(full),
                f"; seeds {', '.join(partial)} unfinished" if partial else "",
            )
        mean, low, high, note = pibt_cache[key]
        path = Path(policy_file) if policy_file else Path(run) / "policy_best.pt"
        actor = make_qvalue_actor(load_qnet(cfg, path), cfg.env.num_actions)
        for order in ORDERS:
            cfg.eval.pibt_preference = order
            shield = {**shield_kwargs(cfg, "pibt"), "pibt_seed": args.shield_seed}
            r = evaluate(cfg, actor, shield)
            length = r["action_length"]
            vs = "-" if math.isnan(length) else f"{100 * (length / mean - 1):+.1f}%"
            lines.append(
                f"| {label} (`{path}`) | {args.jobs} (validation_seed "
                f"{int(cfg.eval.validation_seed)}) | {mean:,.1f} ({low:,.1f}-{high:,.1f}){note} "
                f"| {order} | {r['finished']}/{r['jobs']} | {length:,.1f} | {vs} "
                f"| {100 * r['override_rate']:.2f}% |"
            )
            print(lines[-1], flush=True)
    text = "\n".join(
        [
            *results_header(
                "Preference order behind the PIBT shield, on validation jobs",
                command,
                start,
                before,
            ),
            "Shield: `SafetyFilter(fallback='pibt')`, minimal mode, the run's stall fallback, no "
            f"age fallback, shield seed {args.shield_seed}. Order `values`: candidates by the "
            "network's action values; `distance_first`: by distance-to-go, the values breaking "
            "ties. PIBT alone over seeds 0.."
            f"{args.pibt_seeds - 1} on the same jobs (mean over seeds that finished every job). "
            "Action length: mean over finished jobs. Override rate: changed next cells per busy "
            "agent-step.",
            "",
            *lines,
            "",
        ]
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
