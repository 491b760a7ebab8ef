"""The evaluate stage: reported job metrics on the test jobs, behind the safety filter or every
shield (``evaluation.json``, ``shields.json`` / ``shields.md``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sdqn_torchrl._io import atomic_write_json, atomic_write_text
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.pipeline._common import checkpoint_record, output_suffix, policy_file
from sdqn_torchrl.pipeline.convert import load_snn
from sdqn_torchrl.snn import to_spiking_policy
from sdqn_torchrl.training.dqn import make_qvalue_actor, seed_everything
from sdqn_torchrl.training.env_factory import make_eval_env
from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path

__all__ = ["stage_evaluate", "stage_evaluate_shields", "shields_table"]


def stage_evaluate(cfg: Any, run_dir: Path, which: tuple[str, ...] = ("ann", "snn")) -> dict:
    """Job metrics on the **test** jobs (``eval.test_jobs``, ``eval.test_seed``): the ANN as
    trained, the student and the SNN with the safety filter. Reported numbers only: nothing
    reads them to choose or stop anything (selection uses the validation jobs)."""
    from sdqn_torchrl.streams import eval_stream

    results = {}
    path = run_dir / f"evaluation{output_suffix(getattr(cfg.eval, 'output_suffix', ''))}.json"
    if path.exists():
        results = json.loads(path.read_text())
    teacher_path = trained_ann_path(cfg, run_dir)
    teacher = load_qnet(cfg, teacher_path)
    actor = make_qvalue_actor(teacher, cfg.env.num_actions)
    seed, jobs = eval_stream(cfg, "test")
    for name in which:
        seed_everything(seed)
        if name == "ann":
            policy, safety = actor, cfg.eval.safety_filter
        elif name == "student":
            policy, safety = (
                make_qvalue_actor(load_qnet(cfg, run_dir / "student.pt"), cfg.env.num_actions),
                True,
            )
        elif name == "snn":
            policy, safety = to_spiking_policy(actor, snn=load_snn(cfg, run_dir)), True
        else:
            raise ValueError(f"policy must be 'ann', 'student' or 'snn', got {name!r}")
        env = make_eval_env(cfg, safety_filter=safety, stream="test")
        metrics = evaluate_policy(
            env,
            policy,
            seed=seed,
            progress=cfg.progress,
            max_agent_actions=cfg.eval.max_agent_actions,
            threads=cfg.eval.threads,
        )
        results[name] = {
            "job_stream": {"stream": "test", "test_seed": int(cfg.eval.test_seed), "jobs": jobs},
            **checkpoint_record(policy_file(name, run_dir, teacher_path)),
            "safety_filter": safety,
            "safety_fallback": cfg.eval.safety_fallback if safety else None,
            **metrics.summary(),
            "jobs_detail": metrics.to_dict(),
        }
    atomic_write_json(path, results, default=float)
    return results


def _shield_spec(cfg: Any, name: str) -> tuple[str, int | None]:
    """``"stay" | "best_safe" | "pibt" | "pibt:K" | "pibt:none"`` -> (fallback, age fallback)."""
    if name in ("stay", "best_safe", "none"):
        return name, None
    if name == "pibt":
        return "pibt", cfg.eval.pibt_age_fallback
    if name.startswith("pibt:"):
        k = name.split(":", 1)[1]
        if k == "none" or k.isdigit():
            return "pibt", None if k == "none" else int(k)
    raise ValueError(
        f"eval.shields entries must be 'stay', 'best_safe', 'pibt', 'pibt:<K>' or 'pibt:none', "
        f"got {name!r}"
    )


def stage_evaluate_shields(
    cfg: Any,
    run_dir: Path,
    which: tuple[str, ...] = ("ann", "snn"),
    shields: tuple[str, ...] = ("stay", "best_safe", "pibt"),
) -> dict:
    """Every policy of ``which`` behind every shield of ``shields`` on the **test** jobs
    (``eval.test_jobs``, ``eval.test_seed``; reported numbers only).

    Writes ``shields.json`` (merged with an existing one) and ``shields.md``. Next to the job
    metrics each row has ``override_rate``: the shield's overrides per busy agent-step (summed
    over jobs): a shield that overrides most actions is a planner, not a learned policy.
    """
    from sdqn_torchrl.streams import eval_stream
    from sdqn_torchrl.training.env_factory import pibt_options
    from sdqn_torchrl.training.guided import add_shield

    seed, jobs = eval_stream(cfg, "test")
    suffix = output_suffix(getattr(cfg.eval, "output_suffix", ""))
    path = run_dir / f"shields{suffix}.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    results = data.setdefault("results", {})
    actor = teacher_path = None
    if set(which) - {"pibt"}:
        teacher_path = trained_ann_path(cfg, run_dir)
        actor = make_qvalue_actor(load_qnet(cfg, teacher_path), cfg.env.num_actions)
    for name in which:
        if name == "ann":
            policy = actor
        elif name == "student":
            policy = make_qvalue_actor(load_qnet(cfg, run_dir / "student.pt"), cfg.env.num_actions)
        elif name == "snn":
            policy = to_spiking_policy(actor, snn=load_snn(cfg, run_dir))
        elif name == "pibt":  # the planner itself on the same jobs: the baseline row
            from sdqn_torchrl.modules.pibt import PIBTPolicy

            policy = PIBTPolicy(cfg.env.layout, seed=cfg.seed)
        else:
            raise ValueError(f"policy must be 'ann', 'student', 'snn' or 'pibt', got {name!r}")
        for shield in shields if name != "pibt" else ("none",):
            fallback, age = _shield_spec(cfg, shield)
            seed_everything(seed)
            env = make_eval_env(cfg, safety_filter=False, stream="test")
            if fallback != "none":
                kwargs = (
                    {"pibt_age_fallback": age, **pibt_options(cfg)} if fallback == "pibt" else {}
                )
                env = add_shield(env, fallback, **kwargs)
            metrics = evaluate_policy(
                env,
                policy,
                seed=seed,
                progress=cfg.progress,
                max_agent_actions=cfg.eval.max_agent_actions,
                threads=cfg.eval.threads,
                detect_cycles=name != "pibt",  # the planner keeps priorities: not a function
            )
            summary = metrics.summary()
            busy_steps = sum(metrics.agent_actions)
            summary["override_rate"] = (
                sum(metrics.safety_overrides) / busy_steps if busy_steps else float("nan")
            )
            if name != "pibt":
                summary.update(checkpoint_record(policy_file(name, run_dir, teacher_path)))
            summary.update(
                fallback=fallback,
                pibt_age_fallback=age,
                **(pibt_options(cfg) if fallback == "pibt" else {}),
                job_stream={"stream": "test", "test_seed": int(cfg.eval.test_seed), "jobs": jobs},
            )
            results.setdefault(name, {})[shield] = {**summary, "jobs_detail": metrics.to_dict()}
    atomic_write_json(path, data, default=float)
    atomic_write_text(run_dir / f"shields{suffix}.md", shields_table(data))
    return data


def shields_table(data: dict) -> str:
    """Markdown table of a ``shields.json``."""
    lines = [
        "| policy | shield | jobs | completion | finished | action length | makespan | "
        "override rate (per busy agent-step) | collisions / job |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for policy, by_shield in data.get("results", {}).items():
        for shield, m in by_shield.items():
            lines.append(
                f"| {policy} | {shield} | {m['jobs']} | {100 * m['completion_degree']:.2f}% | "
                f"{round(m['finished_fraction'] * m['jobs'])}/{m['jobs']} | "
                f"{m['action_length']:.1f} | {m['makespan']:.1f} | "
                f"{100 * m['override_rate']:.2f}% | {m['collisions']:.1f} |"
            )
    return "\n".join(lines) + "\n"
