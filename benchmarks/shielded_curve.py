"""Learning curves of shielded DDQN runs against the planners, on the runs' own validation jobs.

For each run directory (written by ``sdqn-train experiment=shielded_<n>agv`` or
``shielded_finetune_8agv``) it reads ``eval.csv`` (the validation evaluations behind the run's
shield) and the run's ``config.json``, runs PIBT and token passing alone on the *same* validation
jobs (the run's ``eval.validation_seed`` and ``eval.jobs``), and writes

* a markdown table per run: frames, updates, completion, action length, override rate
  (changed next cells / busy agent-steps), the planners' lines, and where the curve stands
  between the first evaluation and PIBT (the bar of a from-scratch run: at least halfway);
* one figure with action length and override rate against frames, the planners as lines
  (``--out`` with ``.png``).

Usage::

    python benchmarks/shielded_curve.py runs/shielded_8agv runs/shielded_finetune_8agv \
        --out results/shielded_rl/curves.md
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shlex
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average, validation_row  # noqa: E402

from sdqn_torchrl.modules.planners import make_planner  # noqa: E402

PLANNERS = ("pibt", "token_passing")


def read_rows(run_dir: Path) -> list[dict]:
    path = run_dir / "eval.csv"
    if not path.exists():
        raise SystemExit(f"{run_dir}: no eval.csv (pass a run directory written by sdqn-train)")
    with path.open() as f:
        return [
            {k: float(v) if v not in ("", "nan") else math.nan for k, v in r.items()}
            for r in csv.DictReader(f)
        ]


def run_config(run_dir: Path):
    from omegaconf import OmegaConf

    path = run_dir / "config.json"
    if not path.exists():
        raise SystemExit(f"{run_dir}: no config.json (pass a run directory written by sdqn-train)")
    return OmegaConf.create(json.loads(path.read_text()))


def planner_lines(cfg) -> dict[str, dict]:
    """PIBT and token passing alone on the run's validation jobs."""
    from sdqn_torchrl.training.env_factory import make_eval_env

    lines = {}
    for name in PLANNERS:
        env = make_eval_env(cfg, safety_filter=False)
        # PIBT breaks ties at random (seeded); token passing is deterministic
        kwargs = {"seed": int(cfg.seed)} if name == "pibt" else {}
        planner = make_planner(name, env.base_env.layout, **kwargs)
        row = validation_row(cfg, planner, env=env)
        lines[name] = {k: row[k] for k in ("finished", "jobs", "action_length")}
    return lines


def override_rate(row: dict) -> float:
    # eval.csv holds per-job means: overrides / busy agent-steps of the same jobs
    return row["safety_overrides"] / row["agent_actions"] if row["agent_actions"] else math.nan


def table(run_dir: Path, cfg, rows: list[dict], lines: dict[str, dict]) -> list[str]:
    pibt = lines["pibt"]["action_length"]
    start = rows[0]["action_length"]
    out = [
        f"## `{run_dir.name}`: {cfg.env.num_agvs} AGVs, experiment `{cfg.experiment}`, "
        f"{int(cfg.eval.jobs)} validation jobs (validation_seed {int(cfg.eval.validation_seed)})",
        "",
        "Planners alone on the same jobs: "
        + "; ".join(
            f"{n} {v['finished']}/{v['jobs']} finished, action length {v['action_length']:,.1f}"
            for n, v in lines.items()
        )
        + ".",
        "",
        "| frames | updates | completion | finished | action length | vs PIBT | fallen from start to PIBT | override rate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        length = r["action_length"]
        vs = f"{100 * (length / pibt - 1):+.1f}%" if not math.isnan(length) else "-"
        gap = start - pibt
        fallen = (
            f"{100 * (start - length) / gap:.0f}%"
            if not math.isnan(length) and gap > 0 and not math.isnan(start)
            else "-"
        )
        out.append(
            f"| {int(r['frames']):,} | {int(r['updates']):,} | {100 * r['completion_degree']:.1f}% | "
            f"{round(r['finished_fraction'] * r['jobs'])}/{int(r['jobs'])} | "
            + (f"{length:,.1f}" if not math.isnan(length) else "-")
            + f" | {vs} | {fallen} | {100 * override_rate(r):.2f}% |"
        )
    best = min(
        (r for r in rows if not math.isnan(r["action_length"])), key=lambda r: r["action_length"]
    )
    out += [
        "",
        f"Best validation action length {best['action_length']:,.1f} at {int(best['frames']):,} frames "
        f"({100 * (best['action_length'] / pibt - 1):+.1f}% vs PIBT); last evaluation at "
        f"{int(rows[-1]['frames']):,} frames of `algo.total_frames={int(cfg.algo.total_frames):,}`.",
        "",
    ]
    return out


def plot(runs: list[tuple[Path, object, list[dict], dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(runs), 2, figsize=(11, 3.6 * len(runs)), squeeze=False)
    for (run_dir, cfg, rows, lines), (ax_len, ax_ovr) in zip(runs, axes):
        frames = [r["frames"] for r in rows]
        ax_len.plot(frames, [r["action_length"] for r in rows], "o-", label=run_dir.name)
        for (name, v), style in zip(lines.items(), ("--", ":")):
            ax_len.axhline(v["action_length"], linestyle=style, color="k", label=f"{name} alone")
        ax_len.set_title(f"{cfg.env.num_agvs} AGVs: validation action length")
        ax_len.set_xlabel("frames")
        ax_len.set_ylabel("action length (finished jobs)")
        ax_len.legend(fontsize=8)
        ax_ovr.plot(frames, [100 * override_rate(r) for r in rows], "o-", color="tab:red")
        ax_ovr.set_title("override rate (changed next cells / busy agent-steps)")
        ax_ovr.set_xlabel("frames")
        ax_ovr.set_ylabel("%")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument(
        "--out", type=Path, required=True, help="the table (.md); the figure beside it (.png)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = []
    for run_dir in args.runs:
        cfg = run_config(run_dir)
        runs.append((run_dir, cfg, read_rows(run_dir), planner_lines(cfg)))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    argv = " ".join(shlex.quote(a) for a in sys.argv[1:])
    lines = [
        "# Shielded DDQN: validation curves against the planners",
        "",
        f"Command: `python benchmarks/shielded_curve.py {argv}`; load average {load_average()}.",
        "",
    ]
    for run in runs:
        lines += table(*run)
    args.out.write_text("\n".join(lines))
    plot(runs, args.out.with_suffix(".png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
