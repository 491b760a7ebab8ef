"""Per teacher: the DAgger student's imitation ceiling and the teacher's own plan behind the shield.

A student can only beat PIBT behind the PIBT shield if (a) its teacher's own actions, fed to that
shield as the top preference, stay short, and (b) the student imitates the teacher closely. For
each guided run directory (``sdqn-train experiment=guided_<n>agv algo.teacher=<name> ...``) this
script reads the run's ``config.json``, its DAgger agreement logs and ``eval.csv``, and on the
run's own *validation* jobs (``eval.validation_seed``, ``eval.jobs``) runs

* the teacher alone,
* the teacher's actions behind the run's evaluation shield (``eval.safety_fallback`` and the
  ``eval.pibt_*`` options; no action values, so the shield ranks the teacher's action first),
* PIBT alone (the bar),

and writes one markdown row per run: imitation ceiling (held-out exact / set agreement and stay
rate, mean of the last ``--last`` rounds: each round's fresh states are scored before the network
trains on them), the student's best validation action length behind the shield (the run's
``eval.csv``: what keep-best selected) and the three planner rows, each against PIBT.

Usage::

    python benchmarks/teacher_ceiling.py runs/dagger_pibt_8agv runs/dagger_tpz_8agv \
        --out results/teacher_ceiling.md
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average, results_header, validation_row  # noqa: E402
from dagger_agreement import KEYS, read  # noqa: E402
from shielded_curve import read_rows, run_config  # noqa: E402

from sdqn_torchrl.modules.planners import make_planner  # noqa: E402
from sdqn_torchrl.training.guided import make_teacher  # noqa: E402


def planner_row(cfg, name: str, shield: bool) -> dict:
    """``name`` (a teacher of the registry) on the run's validation jobs, alone or shielded."""
    from sdqn_torchrl.training.env_factory import make_eval_env

    env = make_eval_env(cfg, safety_filter=shield)
    layout = env.base_env.layout
    # PIBT breaks ties at random (seeded by the run's seed); token passing is deterministic
    if name == "pibt":
        planner = make_planner("pibt", layout, seed=int(cfg.seed))
    else:
        planner = make_teacher(name, layout, seed=int(cfg.seed))
    return validation_row(cfg, planner, env=env, shielded=shield)


def ceiling(run: Path, last: int) -> dict:
    """Mean held-out agreement of the last ``last`` DAgger rounds, and the number of rounds."""
    rows = read(run)
    tail = [rows[f] for f in sorted(rows)[-last:]]
    if not tail:
        raise SystemExit(f"{run}: no DAgger agreement logs (logs/*/scalars/train/dagger_*.csv)")
    mean = {k: sum(t.get(k, math.nan) for t in tail) / len(tail) for k in KEYS}
    return {**mean, "rounds": len(rows)}


def shield_label(cfg) -> str:
    ev = cfg.eval
    if not ev.safety_filter:
        return "none"
    parts = [str(ev.safety_fallback)]
    if ev.safety_fallback == "pibt":
        parts.append(f"mode {ev.get('pibt_mode', 'minimal')}")
        if ev.get("pibt_age_fallback") is not None:
            parts.append(f"age {ev.pibt_age_fallback}")
        if ev.get("pibt_stall_fallback") is not None:
            parts.append(f"stall {ev.pibt_stall_fallback}")
        parts.append(f"zones {ev.get('pibt_strict_zones', True)}")
    return ", ".join(parts)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="guided (DAgger) run directories")
    parser.add_argument("--last", type=int, default=3, help="rounds averaged at the end")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python benchmarks/teacher_ceiling.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    before = load_average()

    def length(row: dict, pibt: float) -> str:
        value = row["action_length"]
        if math.isnan(value):
            return f"- ({row['finished']}/{row['jobs']})"
        return f"{value:,.1f} ({100 * (value / pibt - 1):+.1f}%, {row['finished']}/{row['jobs']})"

    lines = [
        "| run | AGVs | teacher | rounds | exact | set | stay | student + shield, best (frames) "
        "| teacher alone | teacher + shield (overrides) | PIBT alone |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    shields = []
    for run in map(Path, args.runs):
        cfg = run_config(run)
        teacher = str(cfg.algo.teacher)
        agree = ceiling(run, args.last)
        rows = [r for r in read_rows(run) if not math.isnan(r["action_length"])]
        pibt = planner_row(cfg, "pibt", shield=False)
        alone = planner_row(cfg, teacher, shield=False)
        shielded = planner_row(cfg, teacher, shield=True)
        p = pibt["action_length"]
        if rows:
            best = min(rows, key=lambda r: r["action_length"])
            student = (
                f"{best['action_length']:,.1f} ({100 * (best['action_length'] / p - 1):+.1f}%) "
                f"({int(best['frames']):,})"
            )
        else:
            student = "-"
        lines.append(
            f"| `{run.name}` | {int(cfg.env.num_agvs)} | {teacher} | {agree['rounds']} | "
            f"{100 * agree['dagger_exact']:.1f}% | {100 * agree['dagger_set']:.1f}% | "
            f"{100 * agree['dagger_stay_rate']:.1f}% | {student} | {length(alone, p)} | "
            f"{length(shielded, p)} ({100 * shielded['override_rate']:.2f}%) | "
            f"{p:,.1f} ({pibt['finished']}/{pibt['jobs']}) |"
        )
        shields.append(
            f"- `{run.name}`: {int(cfg.eval.jobs)} validation jobs (validation_seed "
            f"{int(cfg.eval.validation_seed)}), shield: {shield_label(cfg)}."
        )
        print(lines[-1], flush=True)
    text = "\n".join(
        [
            *results_header(
                "Imitation ceiling per teacher, and the teacher's own plan behind the shield",
                command,
                start,
                before,
            ),
            "Per run, on its own validation jobs (the jobs keep-best selected on; no test job is "
            f"read). exact / set / stay: held-out agreement with the teacher, mean of the last "
            f"{args.last} DAgger rounds (each round's fresh states, shielded, scored before the "
            "network trains on them): the teacher's own action / a move of its equally good set "
            "/ the network's stay rate on busy AGVs. Student + shield: the best validation action "
            "length in the run's `eval.csv` (behind the run's evaluation shield). Teacher + "
            "shield: the teacher's actions fed to the same shield as the top preference. Action "
            "lengths: mean over finished jobs, vs PIBT alone on the same jobs, finished/jobs.",
            "",
            *lines,
            "",
            *shields,
            "",
        ]
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
