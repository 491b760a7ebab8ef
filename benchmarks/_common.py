"""Helpers shared by the benchmark scripts (run as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import os


def load_average() -> str:
    """The 1/5/15-minute load averages (the machine may be shared), or ``"n/a"``."""
    if not hasattr(os, "getloadavg"):
        return "n/a"
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def validation_row(cfg, policy, env=None, shielded: bool = False) -> dict:
    """``policy`` on the validation jobs of ``cfg`` (``cfg.eval.validation_seed``,
    ``cfg.eval.jobs``): finished jobs, action length (mean over finished jobs) and, if
    ``shielded``, the override rate (changed next cells per busy agent-step).

    ``env``: the evaluation env (default: ``make_eval_env(cfg, safety_filter=False)``).
    """
    import math

    from sdqn_torchrl.evaluation import evaluate_policy
    from sdqn_torchrl.streams import eval_stream
    from sdqn_torchrl.training.env_factory import make_eval_env

    seed, _ = eval_stream(cfg, "validation")
    env = make_eval_env(cfg, safety_filter=False) if env is None else env
    m = evaluate_policy(
        env,
        policy,
        seed=seed,
        detect_cycles=False,  # planners keep hidden state: a repeated state is no loop
        max_agent_actions=cfg.eval.max_agent_actions,
        threads=1,
    )
    busy = sum(m.agent_actions)
    return {
        "finished": sum(m.finished),
        "jobs": len(m.finished),
        "action_length": m.summary()["action_length"],
        "override_rate": sum(m.safety_overrides) / busy if shielded and busy else math.nan,
    }


def results_header(title: str, command: str, started: str, load_start: str) -> list[str]:
    """The first lines of a results file: its title, the command that wrote it, when, the load
    at the start and now, and torch's version (one thread, as the benchmarks run)."""
    import torch

    return [
        f"# {title}",
        "",
        f"Command: `{command}`",
        "",
        f"{started}; load average (1/5/15 min) {load_start} at the start, {load_average()} at "
        f"the end; torch {torch.__version__}, 1 thread.",
        "",
    ]
