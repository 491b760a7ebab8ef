"""Job-seed streams: which jobs train, select and report a policy.

A run draws its warehouse jobs from four disjoint streams:

* ``train``: the training env's jobs (base seed ``seed``);
* ``collect``: the trajectory collection of the SNN stage, the student's training (and held-out)
  states (base seed ``collect.seed``);
* ``validation``: every decision made on job metrics: the periodic evaluation of
  ``eval.csv``, keep-best (``policy_best.pt``), stopping behaviour cloning (base seed
  ``eval.validation_seed``);
* ``test``: reported numbers only: ``sdqn-eval``, the pipeline's evaluate stage and its summary
  (base seed ``eval.test_seed``). No code path reads a test metric to decide anything.

The env of a stream is seeded with :func:`stream_seed`, a 63-bit hash of ``(stream, base seed)``;
its job ``i`` is the ``i``-th warehouse of that env. Two streams therefore never start from one
generator seed, even when their base seeds are equal (``eval.validation_seed=7 eval.test_seed=7``
still gives two different job sets), and two jobs of different streams coincide only if two
different generator seeds draw the same order of all pods (about ``1 / num_pods!``).
:func:`job_orders` exposes the pod orders so tests (and users) can check disjointness.
"""

from __future__ import annotations

import hashlib
from typing import Any

import torch

__all__ = ["STREAMS", "stream_seed", "eval_stream", "check_eval_config", "job_orders"]

STREAMS = ("train", "collect", "validation", "test")


def stream_seed(stream: str, seed: int) -> int:
    """The env seed of ``stream``'s jobs for base seed ``seed`` (deterministic, in ``[0, 2**63)``).

    Examples:
        >>> stream_seed("test", 0) != stream_seed("validation", 0)
        True
        >>> stream_seed("test", 0) == stream_seed("test", 0)
        True
    """
    if stream not in STREAMS:
        raise ValueError(f"stream must be one of {STREAMS}, got {stream!r}")
    digest = hashlib.sha256(f"sdqn-torchrl/{stream}/{int(seed)}".encode()).digest()
    return int.from_bytes(digest[:8], "little") % (2**63)


def eval_stream(cfg: Any, stream: str) -> tuple[int, int]:
    """``(env seed, number of jobs)`` of the ``validation`` or ``test`` stream of ``cfg.eval``.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> cfg = TrainConfig()
        >>> eval_stream(cfg, "test")[1], eval_stream(cfg, "validation")[1]
        (10, 5)
    """
    check_eval_config(cfg)
    if stream == "validation":
        return stream_seed("validation", cfg.eval.validation_seed), int(cfg.eval.jobs)
    if stream == "test":
        return stream_seed("test", cfg.eval.test_seed), int(cfg.eval.test_jobs)
    raise ValueError(f"evaluation stream must be 'validation' or 'test', got {stream!r}")


def check_eval_config(cfg: Any) -> None:
    """Refuse the removed ``eval.seed`` key (it selected and reported on the same jobs)."""
    if getattr(cfg.eval, "seed", None) is not None:
        raise ValueError(
            f"eval.seed={cfg.eval.seed} was removed: it chose the policy and reported it on the "
            "same jobs. Use eval.validation_seed=<n> (selection, early stopping, keep-best, "
            "eval.csv) and eval.test_seed=<m> (the reported numbers: sdqn-eval, the pipeline)."
        )
    if int(cfg.eval.test_jobs) < 1 or int(cfg.eval.jobs) < 1:
        raise ValueError(
            f"eval.jobs (validation) and eval.test_jobs must be >= 1, got {cfg.eval.jobs} and "
            f"{cfg.eval.test_jobs}"
        )


def job_orders(env) -> torch.Tensor:
    """The pod order of every warehouse's current job ``[N, num_pods]`` (after a reset).

    Two jobs are the same job iff their orders are equal (station draws follow the generator).

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", batch_size=[3], seed=stream_seed("test", 0))
        >>> _ = env.reset()
        >>> job_orders(env).shape
        torch.Size([3, 100])
    """
    base = env.base_env if hasattr(env, "base_env") else env
    return base._order.clone()
