"""The multi-agent learners on the ``paper`` layout, trained and tested through the PIBT shield.

For every fleet size of ``--agvs`` and every learner of ``--learners`` (IQL = ``algo=ddqn``,
VDN, QMIX, IPPO, MAPPO), and every training shield of ``--train-shields``:

1. ``--train``: one ``sdqn-train`` run into ``<runs>/<learner>_<n>agv_<shield>`` (skipped when
   its ``summary.json`` exists), one after another, ``nice -n 10``, one thread. Every learner of
   a fleet size gets the same frame budget (``--frames N=FRAMES``) and the env, encoder,
   shaping, step cost and validation of ``experiment=shielded_<n>agv``: the Q-learners compose
   the preset itself (``experiment=shielded_<n>agv algo=<learner>``, its DQN keys included);
   the PPO learners, whose schema refuses the preset's DQN keys, get its non-``algo`` keys and
   its shield keys explicitly (:data:`PRESET_KEYS`), checked against the preset's composed
   config before anything trains (:func:`check_same_setup`). Budget-bound keys scale with the
   budget: epsilon anneals over half of it (``algo.eps_frames``, as the 2-AGV preset's 200k of
   400k), the validation runs at the first batch, every ``eval.every_frames`` (half the
   budget, or ``--eval-every N=FRAMES``) and at the end. ``<shield>=none`` trains without the shield
   (``algo.shield=none``) and validates behind the ``stay`` filter.
2. ``--archive``: ``sdqn-archive`` copies each run's ``eval.csv``, ``config.json``,
   ``summary.json`` and ``policy_best.pt`` into ``<results>/<run name>`` (with ARCHIVE.json).
3. The table (always): each trained network's ``policy_best.pt`` (kept by the validation jobs:
   nothing here reads the test jobs to choose anything), read from the archived folder, on the
   **test** jobs (``eval.test_seed``, ``--jobs`` jobs in one batch) behind the PIBT shield, and
   the networks trained without the shield behind ``stay`` and PIBT; PIBT and token passing
   alone on the same jobs as reference rows. Rows are :func:`learned_vs_planners.run_row`'s
   (completion, finished jobs, action length, makespan, collisions, override rate, timings),
   the config ``experiment=shielded_<n>agv`` (its encoder planes, ``eval.pibt_mode=replan``,
   ``eval.pibt_stall_fallback=16``).

Writes ``--out`` (markdown: command, CPU, load, dates, the training commands, the table) and the
rows next to it as ``.json`` and ``.csv``.

    python benchmarks/marl_table.py --agvs 2 8 --frames 2=50000 8=25000 --train --archive \\
        --out results/marl/README.md
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average  # noqa: E402
from learned_vs_planners import run_row  # noqa: E402
from quickstart_time import cpu_description  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

LEARNERS = ("ddqn", "vdn", "qmix", "ippo", "mappo")
LABELS = {"ddqn": "IQL (ddqn)", "vdn": "VDN", "qmix": "QMIX", "ippo": "IPPO", "mappo": "MAPPO"}
Q_LEARNERS = ("ddqn", "vdn", "qmix")
PLANNERS = ("pibt", "token_passing")
#: ``experiment=shielded_<n>agv``'s keys outside ``algo``, and its shield keys: what the PPO
#: learners are given explicitly (their schema refuses the preset's DQN keys)
PRESET_KEYS = (
    "env.num_actions=5",
    "env.num_envs=16",
    "encoder.pod_map=true",
    "encoder.others_loaded=true",
    "encoder.others_targets=true",
    "encoder.higher_priority=true",
    "shaping.distance=path",
    "algo.shield=pibt",
    "algo.shield_action=executed",
    "algo.step_cost=0.01",
    "eval.jobs=5",
    "eval.max_steps=8000",
    "eval.safety_filter=true",
    "eval.safety_fallback=pibt",
    "eval.pibt_mode=replan",
    "eval.pibt_stall_fallback=16",
    "threads=1",
)
#: what must be the same for every learner of a fleet size (the env, reward, planes, validation)
SAME = ("env", "collision", "stall", "shaping", "encoder", "eval", "seed")
SAME_ALGO = ("shield", "shield_action", "step_cost", "override_penalty", "total_frames")
ARCHIVED = ("eval.csv", "config.json", "summary.json", "policy_best.pt")


def run_name(learner: str, agvs: int, shield: str) -> str:
    return f"{learner}_{agvs}agv_{shield}"


def train_overrides(
    learner: str, agvs: int, frames: int, shield: str, every: int | None = None
) -> list[str]:
    """The ``sdqn-train`` overrides of one run (without ``hydra.run.dir``); ``every``: the
    validation cadence (default: half the budget)."""
    budget = [
        f"algo.total_frames={frames}",
        f"eval.every_frames={every or max(frames // 2, 1)}",
        f"checkpoint_every_frames={frames}",
    ]
    if learner in Q_LEARNERS:
        args = [f"experiment=shielded_{agvs}agv", f"algo={learner}", "collector=single"]
        args += [*budget, f"algo.eps_frames={max(frames // 2, 1)}"]
    else:
        args = [f"algo={learner}", f"env.num_agvs={agvs}", *PRESET_KEYS, *budget]
    if shield == "none":
        args += ["algo.shield=none", "eval.safety_fallback=stay"]
    return [*args, "progress=false", "logger=csv"]


def compose(overrides: list[str]) -> Any:
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from sdqn_torchrl.apps._hydra import CONFIG_PATH

    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return hydra_compose("config", overrides)


def check_same_setup(
    plan: list[tuple[str, int, str]], frames: dict[int, int], every: dict[int, int] | None = None
) -> None:
    """Fail unless every learner of a fleet size and training shield composes the same env,
    reward, encoder, validation and budget (the sections :data:`SAME`, the keys
    :data:`SAME_ALGO`)."""
    from omegaconf import OmegaConf

    seen: dict[tuple[int, str], tuple[str, dict]] = {}
    for learner, agvs, shield in plan:
        cfg = compose(train_overrides(learner, agvs, frames[agvs], shield, (every or {}).get(agvs)))
        setup = {k: OmegaConf.to_container(cfg[k]) if k != "seed" else cfg.seed for k in SAME}
        setup["algo"] = {k: str(cfg.algo[k]) for k in SAME_ALGO}
        first = seen.setdefault((agvs, shield), (learner, setup))
        if setup != first[1]:
            diff = [k for k in setup if setup[k] != first[1][k]]
            raise SystemExit(
                f"marl_table: {learner} at {agvs} AGVs ({shield}) composes another {diff} than "
                f"{first[0]}: fix PRESET_KEYS or train_overrides"
            )


def train(plan, frames, every, runs: Path, log_dir: Path) -> list[dict]:
    """Train every run of ``plan`` that has no ``summary.json`` yet, one after another."""
    done = []
    for learner, agvs, shield in plan:
        run_dir = runs / run_name(learner, agvs, shield)
        overrides = train_overrides(learner, agvs, frames[agvs], shield, every.get(agvs))
        args = [*overrides, f"hydra.run.dir={_rel(run_dir)}"]
        if (run_dir / "summary.json").is_file():
            print(f"# {run_dir}: trained already", flush=True)
            continue
        log = log_dir / f"{run_name(learner, agvs, shield)}.log"
        command = ["nice", "-n", "10", sys.executable, "-m", "sdqn_torchrl.apps.train", *args]
        print(f"# {shlex.join(command)} > {log}", flush=True)
        start = time.perf_counter()
        with log.open("w") as out:
            rc = subprocess.run(
                command, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=_env()
            ).returncode
        print(f"# rc={rc} in {time.perf_counter() - start:.0f} s", flush=True)
        if rc != 0:
            raise SystemExit(f"marl_table: training {run_dir} failed (rc={rc}), see {log}")
        done.append({"run": str(run_dir), "seconds": time.perf_counter() - start})
    return done


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def archive(plan, runs: Path, results: Path) -> None:
    """``sdqn-archive`` the files the table reads (:data:`ARCHIVED`) of every trained run."""
    for learner, agvs, shield in plan:
        name = run_name(learner, agvs, shield)
        if not (runs / name / "summary.json").is_file():
            continue
        if all((results / name / f).is_file() for f in ARCHIVED):
            continue
        command = [
            sys.executable,
            "-m",
            "sdqn_torchrl.apps.archive",
            f"source={runs / name}",
            f"out={results / name}",
            f"files=[{','.join(ARCHIVED)}]",
            "overwrite=true",
        ]
        subprocess.run(command, cwd=ROOT, check=True, env=_env())


def _rel(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def eval_config(agvs: int, jobs: int) -> Any:
    """The evaluation config: ``experiment=shielded_<agvs>agv`` with ``jobs`` test jobs."""
    return compose(
        [f"experiment=shielded_{agvs}agv", f"env.num_agvs={agvs}", f"eval.test_jobs={jobs}"]
        + ["progress=false"]
    )


def load_policy(cfg: Any, folder: Path) -> tuple[Any, Path]:
    """The greedy actor of ``folder/policy_best.pt`` (logits or Q-values as action values)."""
    from sdqn_torchrl.config.run_config import read_run_config
    from sdqn_torchrl.training.dqn import make_qvalue_actor
    from sdqn_torchrl.training.policy_files import load_qnet

    recorded = read_run_config(folder) or {}
    for key in ("encoder",):
        mine = {k: cfg[key][k] for k in recorded.get(key, {})}
        if mine != {k: v for k, v in recorded.get(key, {}).items()}:
            raise SystemExit(f"marl_table: {folder} was trained with another {key}: {recorded}")
    path = folder / "policy_best.pt"
    return make_qvalue_actor(load_qnet(cfg, path), cfg.env.num_actions), path


def _num(value: Any, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:,.{digits}f}"


def markdown(rows: list[dict], header: dict) -> str:
    lines = [
        "# Multi-agent learners through the PIBT shield (`benchmarks/marl_table.py`)",
        "",
        f"Command: `{header['command']}`",
        "",
        f"CPU: {header['cpu']}; load average (1/5/15 min) {header['load_start']} at the start, "
        f"{header['load_end']} at the end; torch {torch.__version__}, 1 thread; "
        f"{header['started']} to {header['ended']} UTC.",
        "",
        "**Reduced budget.** Every learner of a fleet size trained for the same number of frames "
        "(env steps x 16 warehouses): "
        + ", ".join(f"{n} AGVs: {f:,}" for n, f in header["frames"].items())
        + ". The shielded DDQN presets (`experiment=shielded_<n>agv`) train for 400,000 (2 AGVs) "
        "and 2,000,000 (8 AGVs) frames; these runs had a fraction of that, one seed each, so "
        "the rows compare the learners at a small budget, not at convergence. The Q-learners' "
        "4,096 random frames (the preset's `algo.init_random_frames`) are "
        + ", ".join(f"{4096 / f:.0%} of it at {n} AGVs" for n, f in header["frames"].items())
        + ".",
        "",
        "Setup: the env, encoder planes (pod map, other loaded AGVs, other targets, higher "
        "priority), reward (+1 per leg, path-distance shaping, step cost 0.01), training shield "
        "(`algo.shield=pibt`, `shield_action=executed`) and validation (5 jobs behind the PIBT "
        "shield, `pibt_mode=replan`, `pibt_stall_fallback=16`) of `experiment=shielded_<n>agv` "
        "for every learner; the Q-learners also its DQN keys (batch 128, 1 update per 128 "
        "frames, lr 5e-4, gamma 0.95, 4,096 random frames, epsilon 1 -> 0.05) with epsilon "
        "annealed over half the budget; validation at the first batch, then every "
        + ", ".join(f"{f:,} frames at {n} AGVs" for n, f in header["every"].items())
        + " and at the end; the PPO learners their `conf/algo` defaults (2,048 "
        "frames per batch, 4 epochs of 256-sample minibatches, lr 3e-4). `<learner>_<n>agv_none`"
        " runs trained without the shield (validated behind `stay`). Each network is its run's "
        "`policy_best.pt`, kept by the validation jobs (never the test jobs), archived with "
        "`sdqn-archive` in the folder of its name.",
        "",
        f"Test jobs: the `test` stream, base seed {header['test_seed']} (`eval.test_seed`), "
        f"{header['jobs']} jobs per row in one batch, layout `paper`; every row of a fleet size "
        "runs the same jobs (`jobs`: a hash of their pod orders). Caps: "
        f"{header['max_steps']:,} env steps, {header['max_agent_actions']:,} busy-AGV actions.",
        "",
        "| AGVs | policy | trained with | frames | shield (test) | jobs | completion | finished "
        "| action length | makespan | collisions | override rate | decision ms/step | train s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        planner = r["policy"] in PLANNERS
        lines.append(
            f"| {r['agvs']} | {r['label']} | {r.get('trained_with', '-')} "
            f"| {_num(r.get('frames'), 0)} | {r['shield']} "
            f"| {r['jobs']} ({r['jobs_fingerprint']}) | {100 * r['completion_degree']:.2f}% "
            f"| {r['finished']}/{r['jobs']} | {_num(r['action_length'])} "
            f"| {_num(r['makespan'])} | {r['collisions']} "
            f"| {'-' if planner or r['shield'] == 'none' else _num(100 * r['override_rate'], 2) + '%'} "
            f"| {r['decision_ms_per_step']:.2f} | {_num(r.get('train_seconds'), 0)} |"
        )
    if header["missing"]:
        lines += ["", "Not trained (no run): " + ", ".join(f"`{m}`" for m in header["missing"])]
    lines += [
        "",
        "Action length: the sum of the actions (waits included) of AGVs that have a task, until "
        "the job is done (the paper's metric), and makespan: means over finished jobs. Override "
        "rate: the shield's overrides per busy agent-step. Decision ms/step: network + shield "
        "(or the planner) per batched step of all jobs. Train s: the run's wall clock "
        "(`summary.json`), validation included.",
        "",
        "Training commands (`python -m sdqn_torchrl.apps.train` = `sdqn-train`, run by "
        "`--train` one after another with `nice -n 10`, `OMP_NUM_THREADS=1`):",
        "",
        "```bash",
        *(c for name, c in header["train_commands"].items() if name not in header["missing"]),
        "```",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agvs", type=int, nargs="+", default=[2, 8])
    parser.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    parser.add_argument("--train-shields", nargs="+", default=["pibt"], choices=["pibt", "none"])
    parser.add_argument("--frames", nargs="+", required=True, metavar="N=FRAMES")
    parser.add_argument(
        "--eval-every",
        nargs="*",
        default=[],
        metavar="N=FRAMES",
        help="validation cadence of fleet N (default: half its budget)",
    )
    parser.add_argument("--jobs", type=int, default=10, help="test jobs per row (one batch)")
    parser.add_argument("--train", action="store_true", help="train the missing runs first")
    parser.add_argument("--archive", action="store_true", help="sdqn-archive the trained runs")
    parser.add_argument("--no-table", action="store_true", help="train / archive only")
    parser.add_argument("--runs", default="runs/marl")
    parser.add_argument("--out", default="results/marl/README.md")
    args = parser.parse_args(argv)
    frames, every = _per_fleet(args.frames, "--frames"), _per_fleet(args.eval_every, "--eval-every")
    missing_budget = [n for n in args.agvs if n not in frames]
    if missing_budget:
        raise SystemExit(f"--frames has no budget for {missing_budget} AGVs")
    torch.set_num_threads(1)
    command = "python benchmarks/marl_table.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    runs, out = ROOT / args.runs, ROOT / args.out
    results = out.parent
    plan = [(ln, n, s) for n in args.agvs for s in args.train_shields for ln in args.learners]
    check_same_setup(plan, frames, every)
    if args.train:
        (ROOT / "logs").mkdir(exist_ok=True)
        train(plan, frames, every, runs, ROOT / "logs")
    if args.archive:
        archive(plan, runs, results)
    if args.no_table:
        return []

    header: dict[str, Any] = {
        "command": command,
        "cpu": cpu_description()[0],
        "load_start": load_average(),
        "started": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "jobs": args.jobs,
        "frames": {n: frames[n] for n in args.agvs},
        "every": {n: every.get(n, max(frames[n] // 2, 1)) for n in args.agvs},
        "missing": [],
        # run name -> its training command (the README lists those of the runs it tables)
        "train_commands": {
            run_name(ln, n, s): "sdqn-train "
            + shlex.join(
                [
                    *train_overrides(ln, n, frames[n], s, every.get(n)),
                    f"hydra.run.dir={args.runs}/{run_name(ln, n, s)}",
                ]
            )
            for ln, n, s in plan
        },
    }
    print(f"# {command}\n# CPU: {header['cpu']}; load average {header['load_start']}", flush=True)
    from sdqn_torchrl.modules.planners import make_planner

    rows: list[dict] = []
    results.mkdir(parents=True, exist_ok=True)
    for agvs in args.agvs:
        cfg = eval_config(agvs, args.jobs)
        header.update(
            test_seed=int(cfg.eval.test_seed),
            max_steps=int(cfg.eval.max_steps),
            max_agent_actions=int(cfg.eval.max_agent_actions),
        )
        todo = [(p, None, None) for p in PLANNERS]
        for learner, n, shield in plan:
            if n != agvs:
                continue
            folder = results / run_name(learner, agvs, shield)
            if not (folder / "policy_best.pt").is_file():
                folder = runs / run_name(learner, agvs, shield)
            if not (folder / "policy_best.pt").is_file():
                header["missing"].append(run_name(learner, agvs, shield))
                continue
            for test_shield in ("pibt",) if shield == "pibt" else ("stay", "pibt"):
                todo.append((learner, shield, test_shield, folder))
        for item in todo:
            if item[0] in PLANNERS:
                name = item[0]
                # PIBT breaks ties at random: seeded by cfg.seed (token passing has no RNG)
                kwargs = {"seed": int(cfg.seed)} if name == "pibt" else {}
                policy = make_planner(name, cfg.env.layout, **kwargs)
                row = run_row(cfg, name, None, policy, None)
                row.update(label=f"{name} (planner alone)")
            else:
                learner, shield, test_shield, folder = item
                policy, path = load_policy(cfg, folder)
                row = run_row(cfg, learner, test_shield, policy, None)
                summary = json.loads((folder / "summary.json").read_text())
                row.update(
                    label=LABELS[learner],
                    trained_with="PIBT shield" if shield == "pibt" else "no shield",
                    frames=summary.get("frames"),
                    train_seconds=summary.get("wall_clock"),
                    network=_rel(path),
                )
            row.pop("jobs_detail", None)
            rows.append(row)
            print(
                {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}, flush=True
            )
            header.update(
                load_end=load_average(),
                ended=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
            )
            # written after every row: a long run that is stopped keeps what it measured
            out.write_text(markdown(rows, header))
            out.with_suffix(".json").write_text(
                json.dumps({"header": header, "rows": rows}, indent=1, default=float)
            )
            write_csv(rows, out.with_suffix(".csv"))
    print(markdown(rows, header))
    return rows


def _per_fleet(items: list[str], option: str) -> dict[int, int]:
    """``["2=50000", "8=20000"]`` -> ``{2: 50000, 8: 20000}``."""
    out = {}
    for item in items:
        agvs, sep, value = item.partition("=")
        if not sep or not agvs.isdigit() or not value.isdigit():
            raise SystemExit(f"{option} takes N=FRAMES (e.g. 2=50000), got {item!r}")
        out[int(agvs)] = int(value)
    return out


CSV_COLUMNS = (
    "agvs",
    "policy",
    "label",
    "trained_with",
    "frames",
    "shield",
    "jobs",
    "jobs_fingerprint",
    "completion_degree",
    "finished",
    "action_length",
    "makespan",
    "collisions",
    "override_rate",
    "decision_ms_per_step",
    "train_seconds",
    "network",
)


def write_csv(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in CSV_COLUMNS})


if __name__ == "__main__":
    main()
