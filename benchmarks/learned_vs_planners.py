"""Learned fleets against the planners they learned from, on the same test jobs in one run.

For every fleet size of ``--agvs`` (``paper`` layout) and on one set of test jobs (the repo's
``test`` job stream, base seed ``--job-seed``, ``--jobs`` warehouses in one batch), the rows:

* ``pibt``: PIBT alone (:func:`sdqn_torchrl.modules.planners.make_planner`); with
  ``--planner-seeds N``, one row per seed ``cfg.seed .. cfg.seed + N - 1`` (PIBT breaks ties
  among equal-distance moves at random, so one seed is one sample of the planner) and a line
  under the table with their mean and range, the figure a learned row is compared with;
* ``token_passing``: token passing alone; ``token_passing_zones``: token passing that plans
  within the shield's dead-end-zone rule (``make_planner("token_passing_zones")``);
* ``ann``: the trained DAgger network (the teacher, ``policy.pt``) behind each shield of
  ``--shields``: ``pibt`` (the CS-PIBT shield, ``SafetyFilter(fallback="pibt")`` with the
  experiment's age fallback, as ``sdqn-eval eval.shields=[pibt]`` adds it) and ``stay`` (the
  paper's stop filter);
* ``snn``: the converted student (``snn.json``: k, T, spike mode and readout, rebuilt with
  :func:`sdqn_torchrl.pipeline.convert.load_snn`, as ``sdqn-eval policy=snn`` does) behind the
  same shields.

The PIBT shield breaks ties and sets agent priorities with its own seeded random stream
(``SafetyFilter(pibt_seed=)``), so a network row behind it is one sample too: with
``--shield-seeds N`` every network row behind the PIBT shield runs with shield seeds
``0 .. N - 1`` and gets the same mean-and-range line as PIBT's seeds.

Columns: completion degree, finished jobs, action length and makespan (means over finished
jobs; :class:`~sdqn_torchrl.evaluation.JobMetrics`), collisions, the shield's override rate
(its overrides per busy agent-step, as the shield counts them), and the time of one batched
step (all jobs of the row): the planner's or the shield's milliseconds, the network's, and the
rest (env step, encoder, bookkeeping). The policy call is timed with ``planner_job.py``'s
:class:`Timed`; the shield runs inside ``env.step`` and is timed around its own inverse
transform. Decision latency = (network + shield) per batched step, and divided by the decisions
of that step (jobs x AGVs: the network evaluates every AGV of every warehouse each step).

Every env is built by the repo's factory (:func:`~sdqn_torchrl.training.env_factory.make_eval_env`)
from the composed Hydra config ``experiment=guided_<n>agv`` plus the fleet's encoder overrides
(:data:`FLEETS`), so the observation planes are the ones each network was trained on, and the
planners run on exactly the same jobs (checked: the ``jobs`` column fingerprints each row's pod
orders).

    python benchmarks/learned_vs_planners.py --agvs 2 4 8 --jobs 10 --out results/learned_vs_planners.md
    python benchmarks/learned_vs_planners.py --agvs 8 --policies pibt snn --shields pibt \
        --source 8=runs/my_8agv_run --out /tmp/mine.md
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import shlex
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average  # noqa: E402
from planner_job import Timed  # noqa: E402
from quickstart_time import cpu_description  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: The richer fleet planes every committed 2/4/8-AGV network was trained with (their READMEs'
#: ``RICH``): pod map, other loaded AGVs, other busy AGVs' targets, AGVs of higher PIBT priority.
RICH = (
    "encoder.pod_map=true",
    "encoder.others_loaded=true",
    "encoder.others_targets=true",
    "encoder.higher_priority=true",
)


@dataclass(frozen=True)
class FleetSource:
    """Where one fleet size's networks live and the config they were trained under.

    Attributes:
        teacher: folder of the trained ANN (``policy_best.pt`` if present, else ``policy.pt``:
            :func:`~sdqn_torchrl.training.policy_files.trained_ann_path`).
        snn: folder of the deployed SNN: its ``snn.json`` and the student file it names.
        overrides: Hydra overrides on top of ``experiment=guided_<n>agv`` (the encoder planes).
    """

    teacher: str
    snn: str
    overrides: tuple[str, ...] = field(default=RICH)


#: Fleet size -> the committed networks (``conf/report/paper.yaml``'s ``fleet_runs``, newest
#: folder first, each file from the first folder that has it). Paths are relative to the
#: repository root; ``--source N=DIR`` replaces both folders of fleet N with one run directory
#: and ``--override N=KEY=VALUE`` adds an override.
#: 8 AGVs: the canonical rows are ``results/fleet_8agv_v4/v5``, whose ``snn.json`` equals
#: ``results/fleet_8agv_v4``'s and whose student kept exactly that folder's weights (keep-best
#: rejected its epoch), so the SNN is read from ``results/fleet_8agv_v4``, where ``student.pt`` is.
FLEETS: dict[int, FleetSource] = {
    2: FleetSource(teacher="results/fleet_2agv", snn="results/fleet_2agv_v4/g_quantized"),
    4: FleetSource(teacher="results/fleet_4agv", snn="results/fleet_4agv"),
    8: FleetSource(teacher="results/fleet_8agv", snn="results/fleet_8agv_v4"),
}

POLICIES = ("pibt", "token_passing", "token_passing_zones", "ann", "snn")
PLANNER_ROWS = ("pibt", "token_passing", "token_passing_zones")
SHIELDS = ("pibt", "stay")


class ShieldTimer:
    """Times the shield's inverse transform (it runs inside ``env.step``, out of the policy's
    reach), the first call excluded like :class:`Timed` does."""

    def __init__(self, shield: Any) -> None:
        self.calls, self.seconds, self.first_call = 0, 0.0, 0.0
        inner = shield._inv_call

        def timed(tensordict: TensorDictBase) -> TensorDictBase:
            start = time.perf_counter()
            out = inner(tensordict)
            if self.calls:
                self.seconds += time.perf_counter() - start
            else:
                self.first_call = time.perf_counter() - start
            self.calls += 1
            return out

        # an instance attribute: Compose calls each transform's _inv_call by attribute lookup
        shield._inv_call = timed


def compose_config(agvs: int, overrides: list[str]) -> Any:
    """The Hydra config of ``experiment=guided_<agvs>agv`` with ``overrides``."""
    from hydra import compose, initialize_config_dir

    from sdqn_torchrl.apps._hydra import CONFIG_PATH

    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose("config", [f"experiment=guided_{agvs}agv", "progress=false", *overrides])


def _resolve(path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else ROOT / p


def check_sources(agvs: int, source: FleetSource, policies: list[str]) -> None:
    """Fail before any job runs if a network file of fleet ``agvs`` is missing."""
    problems = []
    if "ann" in policies:
        folder = _resolve(source.teacher)
        if not ((folder / "policy_best.pt").is_file() or (folder / "policy.pt").is_file()):
            problems.append(
                f"{agvs} AGVs, ann rows: the teacher folder {str(folder)!r} has neither "
                "policy_best.pt nor policy.pt"
            )
    if "snn" in policies:
        folder = _resolve(source.snn)
        settings = folder / "snn.json"
        if not settings.is_file():
            problems.append(
                f"{agvs} AGVs, snn rows: the SNN folder {str(folder)!r} has no snn.json "
                "(sdqn-convert writes it)"
            )
        else:
            student = folder / json.loads(settings.read_text())["source"]
            if not student.is_file():
                problems.append(
                    f"{agvs} AGVs, snn rows: the SNN folder {str(folder)!r} has no "
                    f"{student.name} (the student its snn.json names)"
                )
    if problems:
        raise SystemExit(
            "learned_vs_planners: missing network files:\n  "
            + "\n  ".join(problems)
            + "\nPoint --source N=DIR at a run directory that has them, or drop the rows with "
            "--policies."
        )


def jobs_fingerprint(env: Any, seed: int) -> str:
    """A short hash of the pod orders of every job ``env`` starts after ``set_seed(seed)``."""
    from sdqn_torchrl.streams import job_orders

    env.set_seed(seed)
    env.reset()
    orders = job_orders(env).cpu().contiguous()
    return hashlib.sha256(orders.numpy().tobytes()).hexdigest()[:12]


def load_networks(cfg: Any, source: FleetSource, policies: list[str]) -> dict[str, dict]:
    """The ANN and SNN policies of one fleet size, with the files they came from."""
    from sdqn_torchrl._io import file_sha256
    from sdqn_torchrl.pipeline.convert import load_snn
    from sdqn_torchrl.snn import to_spiking_policy
    from sdqn_torchrl.training.dqn import make_qvalue_actor
    from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path

    nets = {}
    if "ann" in policies:
        path = trained_ann_path(cfg, _resolve(source.teacher))
        actor = make_qvalue_actor(load_qnet(cfg, path), cfg.env.num_actions)
        nets["ann"] = {"policy": actor, "file": path, "sha256": file_sha256(path)}
    if "snn" in policies:
        folder = _resolve(source.snn)
        settings = json.loads((folder / "snn.json").read_text())
        student = folder / settings["source"]
        snn = load_snn(cfg, folder)
        # the actor around the student: to_spiking_policy swaps its Q-network for the SNN
        actor = make_qvalue_actor(load_qnet(cfg, student), cfg.env.num_actions)
        nets["snn"] = {
            "policy": to_spiking_policy(actor, snn=snn),
            "file": student,
            "sha256": file_sha256(student),
            "settings": {
                k: settings[k]
                for k in ("timesteps", "first_layer_scale", "spike_mode", "readout")
                if k in settings
            },
        }
    return nets


def run_row(
    cfg: Any,
    name: str,
    shield: str | None,
    policy: TensorDictModuleBase,
    stall_steps: int | None,
    shield_seed: int | None = None,
) -> dict:
    """One row: ``policy`` (behind ``shield``) on the config's test jobs; metrics and timings."""
    from sdqn_torchrl.evaluation import evaluate_policy
    from sdqn_torchrl.streams import eval_stream
    from sdqn_torchrl.training.dqn import seed_everything
    from sdqn_torchrl.training.env_factory import make_eval_env
    from sdqn_torchrl.training.guided import add_shield, shield_kwargs
    from sdqn_torchrl.transforms import SafetyFilter

    seed, jobs = eval_stream(cfg, "test")
    seed_everything(seed)
    env = make_eval_env(cfg, safety_filter=False, stream="test")
    timer = None
    kwargs = {}
    if shield is not None:
        kwargs = shield_kwargs(cfg, shield)
        seeded = {"pibt_seed": shield_seed} if shield == "pibt" and shield_seed is not None else {}
        env = add_shield(env, shield, **kwargs, **seeded)
        timer = ShieldTimer(next(t for t in env.transform if isinstance(t, SafetyFilter)))
    fingerprint = jobs_fingerprint(env, seed)
    timed = Timed(policy)
    start = time.perf_counter()
    metrics = evaluate_policy(
        env,
        timed,
        seed=seed,
        max_agent_actions=cfg.eval.max_agent_actions,
        threads=cfg.eval.threads,
        stall_steps=stall_steps,
        # planners keep hidden state (priorities, reservations): a repeated state is no loop
        detect_cycles=name not in PLANNER_ROWS,
    )
    total = time.perf_counter() - start
    summary = metrics.summary()
    steps = max(timed.calls, 1)
    agvs = int(cfg.env.num_agvs)
    policy_ms = 1e3 * timed.seconds / max(timed.calls - 1, 1)
    shield_ms = 1e3 * timer.seconds / max(timer.calls - 1, 1) if timer is not None else 0.0
    first = timed.first_call + (timer.first_call if timer is not None else 0.0)
    rest_s = total - timed.seconds - (timer.seconds if timer is not None else 0.0) - first
    busy = sum(metrics.agent_actions)
    planner = name in PLANNER_ROWS
    decision_ms = policy_ms + shield_ms
    return {
        "agvs": agvs,
        "policy": name,
        "shield": shield or "none",
        "pibt_age_fallback": kwargs.get("pibt_age_fallback"),
        "job_stream": {"stream": "test", "test_seed": int(cfg.eval.test_seed), "env_seed": seed},
        "jobs": jobs,
        "jobs_fingerprint": fingerprint,
        "completion_degree": summary["completion_degree"],
        "finished": int(sum(metrics.finished)),
        "action_length": summary["action_length"],
        "makespan": summary["makespan"],
        "collisions": int(sum(metrics.collisions)),
        "override_rate": sum(metrics.safety_overrides) / busy if busy else math.nan,
        "steps": steps,
        "decisions_per_step": jobs * agvs,
        "planner_or_shield_ms_per_step": policy_ms if planner else shield_ms,
        "network_ms_per_step": math.nan if planner else policy_ms,
        "decision_ms_per_step": decision_ms,
        "rest_ms_per_step": 1e3 * rest_s / steps,
        "wall_clock_s": total,
        "jobs_detail": metrics.to_dict(),
    }


def _num(value: float, digits: int = 0) -> str:
    return (
        "-"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else (f"{value:,.{digits}f}")
    )


def _us(ms: float, decisions: int) -> str:
    return "-" if math.isnan(ms) else f"{1e3 * ms / decisions:,.1f}"


def markdown(rows: list[dict], header: dict) -> str:
    """The results file: what ran, on which machine and networks, then the table."""
    lines = [
        "# Learned fleets vs planners on the same test jobs (`benchmarks/learned_vs_planners.py`)",
        "",
        f"Command: `{header['command']}`",
        "",
        f"CPU: {header['cpu']}; load average (1/5/15 min) {header['load_start']} at the start, "
        f"{header['load_end']} at the end; torch {torch.__version__}, {header['threads']} "
        f"thread(s); {header['started']} to {header['ended']} UTC.",
        "",
        f"Jobs: the `test` stream, base seed {header['job_seed']} (`eval.test_seed`), "
        f"{header['jobs']} jobs per row in one batch, layout `paper`; every row of a fleet size "
        "runs the same jobs (`jobs`: a hash of their pod orders). Caps: "
        f"{header['max_steps']:,} env steps (`eval.max_steps`), "
        f"{_num(header['max_agent_actions'])} busy-AGV actions (`eval.max_agent_actions`), "
        f"{header['stall']} without a goal.",
        "",
        "Networks (config `experiment=guided_<n>agv` + the overrides):",
        "",
        "| AGVs | overrides | ANN (teacher) | SNN (student) | SNN settings |",
        "|---|---|---|---|---|",
    ]
    for agvs, net in header["networks"].items():
        ann = net.get("ann")
        snn = net.get("snn")
        lines.append(
            f"| {agvs} | {' '.join(net['overrides']) or '-'} "
            f"| {f'`{ann[0]}` ({ann[1][:8]})' if ann else '-'} "
            f"| {f'`{snn[0]}` ({snn[1][:8]})' if snn else '-'} "
            f"| {', '.join(f'{k}={v}' for k, v in snn[2].items()) if snn else '-'} |"
        )
    lines += [
        "",
        "| AGVs | policy | shield | jobs | completion | finished | action length | makespan "
        "| collisions | override rate | planner / shield ms/step | network ms/step "
        "| decision ms/step (network + shield, or planner) | network µs/decision "
        "| decision µs (network + shield, or planner) | rest ms/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        shield = r["shield"]
        if shield == "pibt" and r["pibt_age_fallback"] is not None:
            shield = f"pibt (K={r['pibt_age_fallback']})"
        d = r["decisions_per_step"]
        policy = r["policy"]
        if r.get("planner_seed") is not None and r.get("planner_seeds", 1) > 1:
            policy = f"{policy} (seed {r['planner_seed']})"
        if r.get("shield_seed") is not None and r.get("shield_seeds", 1) > 1:
            policy = f"{policy} (shield seed {r['shield_seed']})"
        lines.append(
            f"| {r['agvs']} | {policy} | {shield} | {r['jobs']} ({r['jobs_fingerprint']}) "
            f"| {100 * r['completion_degree']:.2f}% | {r['finished']}/{r['jobs']} "
            f"| {_num(r['action_length'], 1)} | {_num(r['makespan'], 1)} | {r['collisions']} "
            f"| {_num(100 * r['override_rate'], 2) + '%' if r['shield'] != 'none' else '-'} "
            f"| {r['planner_or_shield_ms_per_step']:.2f} | {_num(r['network_ms_per_step'], 2)} "
            f"| {r['decision_ms_per_step']:.2f} | {_us(r['network_ms_per_step'], d)} "
            f"| {_us(r['decision_ms_per_step'], d)} | {r['rest_ms_per_step']:.2f} |"
        )
    lines += seed_summary(rows)
    lines += [
        "",
        "Action length: the sum of the actions (waits included) of AGVs that have a task, until "
        "the job is done (the paper's metric); action length and makespan are means over "
        "finished jobs. Override rate: the shield's overrides (`safety_overrides`) per busy "
        "agent-step, summed over the row's jobs. Times are per batched step (all jobs of the "
        "row in one call, first call excluded): planner / shield = the planner (planner rows) "
        "or the shield's inverse transform inside `env.step` (network rows); network = the "
        "policy call; rest = the env step, encoder and evaluation bookkeeping. Per decision = "
        "per batched step / (jobs x AGVs): the network evaluates every AGV of every warehouse "
        "each step, so this is the batched cost of one decision, not a batch-1 latency. "
        "Timings on a shared machine: compare within a run.",
    ]
    return "\n".join(lines) + "\n"


def seed_summary(rows: list[dict]) -> list[str]:
    """One line per fleet size and row run with several seeds (PIBT's, or a network's shield
    seeds): the mean action length over the seeds and its range (finished jobs only; seeds
    with an unfinished job are named, not averaged)."""
    groups: dict[tuple[int, str, str, str], list[dict]] = {}
    for r in rows:
        for kind in ("planner", "shield"):
            if r.get(f"{kind}_seeds", 1) > 1:
                key = (r["agvs"], r["policy"], r.get("shield", "none"), kind)
                groups.setdefault(key, []).append(r)
    lines = []
    for (agvs, policy, shield, kind), group in groups.items():
        full = [r for r in group if r["finished"] == r["jobs"]]
        lengths = [r["action_length"] for r in full]
        text = (
            f"mean action length {sum(lengths) / len(lengths):,.1f} "
            f"(range {min(lengths):,.1f} to {max(lengths):,.1f})"
            if lengths
            else "no seed finished every job"
        )
        missing = [str(r[f"{kind}_seed"]) for r in group if r["finished"] != r["jobs"]]
        if missing:
            text += f"; seeds with an unfinished job: {', '.join(missing)}"
        what = policy if kind == "planner" else f"{policy} behind the {shield} shield"
        seeds = "seeds" if kind == "planner" else "shield seeds"
        lines.append(f"- {agvs} AGVs, {what} over {len(group)} {seeds}: {text}.")
    return ["", *lines] if lines else []


def parse_sources(
    items: list[str], overrides: list[str], snn_items: list[str] = ()
) -> dict[int, FleetSource]:
    """:data:`FLEETS` with ``--source N=DIR``, ``--snn-source N=DIR`` and ``--override
    N=KEY=VALUE`` applied (``--snn-source`` after ``--source``: the SNN from another folder)."""
    fleets = dict(FLEETS)
    for option, entries in (("--source", items), ("--snn-source", snn_items)):
        for item in entries:
            agvs, sep, folder = item.partition("=")
            if not sep or not agvs.isdigit() or not folder:
                raise SystemExit(f"{option} takes N=DIR (e.g. 8=runs/my_run), got {item!r}")
            base = fleets.get(int(agvs), FleetSource(teacher=folder, snn=folder))
            if option == "--source":
                fleets[int(agvs)] = replace(base, teacher=folder, snn=folder)
            else:
                fleets[int(agvs)] = replace(base, snn=folder)
    for item in overrides:
        agvs, sep, override = item.partition("=")
        if not sep or not agvs.isdigit() or "=" not in override:
            raise SystemExit(
                f"--override takes N=KEY=VALUE (e.g. 8=encoder.pod_map=false), got {item!r}"
            )
        base = fleets.get(int(agvs), FleetSource(teacher="", snn="", overrides=()))
        fleets[int(agvs)] = replace(base, overrides=(*base.overrides, override))
    return fleets


def main(argv: list[str] | None = None) -> list[dict]:
    """Run the comparison; prints the markdown table and writes it (and ``<out>.json``).

    Returns:
        The rows (one dict per policy and shield per fleet size).
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agvs", type=int, nargs="+", default=[2, 4, 8])
    parser.add_argument("--jobs", type=int, default=10, help="test jobs per row (one batch)")
    parser.add_argument(
        "--job-seed",
        type=int,
        default=None,
        help="base seed of the test jobs (default: eval.test_seed)",
    )
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--shields", nargs="+", default=list(SHIELDS), choices=SHIELDS)
    parser.add_argument(
        "--max-steps", type=int, default=None, help="env steps per job (eval.max_steps)"
    )
    parser.add_argument("--stall-steps", type=int, default=None, help="default: the evaluation's")
    parser.add_argument("--source", action="append", default=[], metavar="N=DIR")
    parser.add_argument(
        "--snn-source",
        action="append",
        default=[],
        metavar="N=DIR",
        help="the SNN of fleet N from this folder (its snn.json), the ANN from --source",
    )
    parser.add_argument("--override", action="append", default=[], metavar="N=KEY=VALUE")
    parser.add_argument(
        "--planner-seeds",
        type=int,
        default=1,
        help="PIBT rows per fleet size, seeds cfg.seed .. cfg.seed + N - 1 (its random tie breaks)",
    )
    parser.add_argument(
        "--shield-seeds",
        type=int,
        default=1,
        help="network rows behind the PIBT shield per fleet size, shield seeds 0 .. N - 1",
    )
    parser.add_argument("--out", default="results/learned_vs_planners.md")
    args = parser.parse_args(argv)
    if args.planner_seeds < 1:
        raise SystemExit(f"--planner-seeds must be >= 1, got {args.planner_seeds}")
    if args.shield_seeds < 1:
        raise SystemExit(f"--shield-seeds must be >= 1, got {args.shield_seeds}")
    torch.set_num_threads(1)
    command = "python benchmarks/learned_vs_planners.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    fleets = parse_sources(args.source, args.override, args.snn_source)
    learned = [p for p in args.policies if p not in PLANNER_ROWS]
    for agvs in args.agvs:
        if learned and agvs not in fleets:
            raise SystemExit(
                f"no networks for {agvs} AGVs: give --source {agvs}=DIR or --policies "
                f"{' '.join(PLANNER_ROWS)}"
            )
        if learned:
            check_sources(agvs, fleets[agvs], learned)

    header: dict[str, Any] = {
        "command": command.strip(),
        "cpu": cpu_description()[0],
        "load_start": load_average(),
        "started": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "threads": torch.get_num_threads(),
        "jobs": args.jobs,
        "networks": {},
    }
    print(
        f"# {header['command']}\n# CPU: {header['cpu']}; load average {header['load_start']}",
        flush=True,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    for agvs in args.agvs:
        source = fleets.get(agvs, FleetSource(teacher="", snn="", overrides=()))
        overrides = [*source.overrides, f"eval.test_jobs={args.jobs}"]
        if args.job_seed is not None:
            overrides.append(f"eval.test_seed={args.job_seed}")
        if args.max_steps is not None:
            overrides.append(f"eval.max_steps={args.max_steps}")
        cfg = compose_config(agvs, overrides)
        header.update(
            job_seed=int(cfg.eval.test_seed),
            max_steps=int(cfg.eval.max_steps),
            max_agent_actions=cfg.eval.max_agent_actions,
            stall=f"{args.stall_steps:,} steps" if args.stall_steps else "20 x cells steps",
        )
        nets = load_networks(cfg, source, learned)
        header["networks"][agvs] = {
            "overrides": list(source.overrides),
            **{
                k: (
                    str(
                        v["file"].relative_to(ROOT) if v["file"].is_relative_to(ROOT) else v["file"]
                    ),
                    v["sha256"],
                    v.get("settings", {}),
                )
                for k, v in nets.items()
            },
        }
        seeds = range(int(cfg.seed), int(cfg.seed) + args.planner_seeds)
        plan = [
            (p, None, seed, None)
            for p in args.policies
            if p in PLANNER_ROWS
            for seed in (seeds if p == "pibt" else [None])
        ]
        plan += [
            (p, s, None, shield_seed)
            for p in args.policies
            if p not in PLANNER_ROWS
            for s in args.shields
            for shield_seed in (range(args.shield_seeds) if s == "pibt" else [None])
        ]
        for name, shield, seed, shield_seed in plan:
            if name in PLANNER_ROWS:
                from sdqn_torchrl.modules.planners import make_planner

                kwargs = {"seed": seed} if seed is not None else {}
                policy = make_planner(name, cfg.env.layout, **kwargs)
            else:
                policy = nets[name]["policy"]
            row = run_row(cfg, name, shield, policy, args.stall_steps, shield_seed)
            if seed is not None:
                row.update(planner_seed=seed, planner_seeds=args.planner_seeds)
            if shield_seed is not None:
                row.update(shield_seed=shield_seed, shield_seeds=args.shield_seeds)
            rows.append(row)
            print(
                {
                    k: round(v, 3) if isinstance(v, float) else v
                    for k, v in row.items()
                    if k != "jobs_detail"
                },
                flush=True,
            )
            # written after every row: a long run that is stopped keeps what it measured
            header.update(
                load_end=load_average(),
                ended=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
            )
            text = markdown(rows, header)
            out.write_text(text)
            out.with_suffix(".json").write_text(
                json.dumps({"header": header, "rows": rows}, indent=1, default=float)
            )
    print(text)
    return rows


if __name__ == "__main__":
    main()
