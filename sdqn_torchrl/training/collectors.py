"""The ``collector`` of a training run: torchrl's own collectors, in-process or scaled out.

``cfg.collector.name`` selects one of :data:`COLLECTORS`; every kind is a torchrl collector
(no process pool, queue or RPC layer of ours):

* ``single``: :class:`~torchrl.collectors.Collector` in the learner's process (collection and
  updates take turns);
* ``multi_sync`` / ``multi_async``: :class:`~torchrl.collectors.MultiSyncCollector` /
  :class:`~torchrl.collectors.MultiAsyncCollector`, ``num_workers`` worker processes, each with
  its own batched ``RMFSEnv`` of ``env.num_envs`` warehouses, while the learner updates;
* ``distributed``: :class:`~torchrl.collectors.distributed.DistributedCollector` (torch.distributed,
  ``backend`` gloo on CPU): ``num_workers`` collection nodes launched by ``launcher`` (``mp``:
  local processes over loopback; ``submitit``: SLURM jobs, ``slurm`` holds the executor's
  parameters; ``submitit_delayed``: the nodes are started by the caller).

The policy (Q-network, epsilon-greedy and, for guided training, the planner's
:class:`~sdqn_torchrl.training.guided.ExpertLabeller`) is sent to the workers, so states are
labelled where they are collected. After every update round the learner pushes the policy's
parameters *and buffers* with torchrl's weight-sync schemes (shared memory for the multi-process
collectors, a gloo broadcast for ``distributed``): epsilon is a buffer of
:class:`~torchrl.modules.EGreedyModule`, so the workers explore with the epsilon of the
learner's frame counter. Evaluation, checkpoints and the replay buffer stay on the learner, so
a resumed run only rebuilds its collector.

Each worker's env gets its own job stream: worker ``i`` is seeded with ``seed + i`` (``seed`` from
the run's training stream), so no two workers replay the same jobs.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs.utils import ExplorationType

__all__ = [
    "COLLECTORS",
    "LAUNCHERS",
    "collector_kind",
    "make_collector",
    "policy_weights",
    "push_every",
    "push_weights",
    "worker_seeds",
]

COLLECTORS = ("single", "multi_sync", "multi_async", "distributed")
LAUNCHERS = ("mp", "submitit", "submitit_delayed")


def collector_kind(cfg: Any) -> str:
    """``cfg.collector.name`` (``"single"`` for configs without a ``collector`` section)."""
    ccfg = getattr(cfg, "collector", None)
    return "single" if ccfg is None else str(ccfg.name)


def push_every(cfg: Any) -> int:
    """``cfg.collector.push_every``: push the weights after every this many batches (default 1).

    ``1`` (the default) sends the policy after every update round, so a worker collects each
    batch with the weights of at most one round ago. ``k > 1`` sends them after every ``k``-th
    round only: ``k - 1`` fewer pushes per ``k`` batches (less learner CPU), at the price of
    workers acting with weights up to ``k`` rounds old (and epsilon up to ``k`` batches behind
    the learner's frame counter). A staleness trade-off, off by default.
    """
    ccfg = getattr(cfg, "collector", None)
    return int(getattr(ccfg, "push_every", 1) or 1) if ccfg is not None else 1


def worker_seeds(seed: int, num_workers: int) -> list[int]:
    """The env seed of each worker: ``seed + i`` (kept below 2**63)."""
    return [(int(seed) + i) % (2**63) for i in range(num_workers)]


def _env_factory(cfg: Any, seed: int, device: str):
    # a picklable constructor: workers build their env from the (plain) config
    from sdqn_torchrl.training.allocator import configure_allocator
    from sdqn_torchrl.training.env_factory import make_train_env

    # runs in the worker's process: its malloc settings are its own
    configure_allocator(getattr(cfg, "allocator", "auto"))

    return make_train_env(cfg, cfg.env.num_envs, seed=seed, device=device)


def _plain_config(cfg: Any) -> Any:
    """The config as a picklable object with attribute access (a DictConfig pickles too, but
    carries Hydra's resolver state; a dataclass or plain namespace is sent as is)."""
    try:
        from omegaconf import DictConfig, OmegaConf
    except ImportError:  # pragma: no cover - hydra is a dependency
        return cfg
    if isinstance(cfg, DictConfig):
        return OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    return cfg


def _check(cfg: Any) -> None:
    ccfg = getattr(cfg, "collector", None)
    if ccfg is None:
        return
    if ccfg.name not in COLLECTORS:
        raise ValueError(
            f"collector.name must be one of {', '.join(COLLECTORS)}, got {ccfg.name!r} "
            "(pick a file of conf/collector/, e.g. `collector=multi_async`)"
        )
    if ccfg.name != "single" and ccfg.num_workers < 1:
        raise ValueError(f"collector.num_workers must be >= 1, got {ccfg.num_workers}")
    if int(getattr(ccfg, "push_every", 1)) < 1:
        raise ValueError(
            f"collector.push_every must be >= 1 (1: push the weights after every update "
            f"round), got {ccfg.push_every}"
        )
    if ccfg.name == "distributed" and ccfg.launcher not in LAUNCHERS:
        raise ValueError(
            f"collector.launcher must be one of {', '.join(LAUNCHERS)}, got {ccfg.launcher!r}"
        )
    fpb, n = int(cfg.algo.frames_per_batch), int(cfg.env.num_envs)
    splits = ccfg.name == "multi_sync" or (ccfg.name == "distributed" and ccfg.sync)
    if splits and fpb % (n * ccfg.num_workers):
        raise ValueError(
            f"collector={ccfg.name} splits algo.frames_per_batch ({fpb}) over "
            f"collector.num_workers ({ccfg.num_workers}) workers of env.num_envs ({n}) "
            f"warehouses: it must be a multiple of {n * ccfg.num_workers}"
        )


def make_collector(
    cfg: Any,
    policy: torch.nn.Module,
    env=None,
    *,
    seed: int,
    init_random_frames: int = 0,
    device: str | torch.device = "cpu",
):
    """The collector ``cfg.collector`` describes, yielding batches of ``algo.frames_per_batch``.

    Args:
        cfg: the run's config (``collector``, ``env``, ``algo`` are read).
        policy: the collection policy (an ``nn.Module``; its parameters and buffers are what
            :func:`push_weights` sends to the workers).
        env: the learner's env, used by ``single`` (the others build their own per worker).
        seed: base env seed of the training stream; worker ``i`` uses ``seed + i``.
        init_random_frames: random-action frames at the start (``single``, ``multi_*``).
        device: device of env, policy and batches.

    Returns:
        A torchrl collector (iterate it; call :func:`push_weights` after each update round and
        ``shutdown()`` at the end).

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> from sdqn_torchrl.training.env_factory import make_env
        >>> from torchrl.collectors import RandomPolicy
        >>> cfg = TrainConfig()
        >>> cfg.env.num_envs, cfg.algo.frames_per_batch = 2, 8
        >>> env = make_env(cfg, 2, seed=0)
        >>> collector = make_collector(cfg, RandomPolicy(env.full_action_spec), env, seed=0)
        >>> next(iter(collector)).shape
        torch.Size([2, 4])
        >>> collector.shutdown()
    """
    _check(cfg)
    kind = collector_kind(cfg)
    ccfg = getattr(cfg, "collector", None)
    device = str(torch.device(device))
    fpb = int(cfg.algo.frames_per_batch)
    common = dict(  # noqa: C408
        frames_per_batch=fpb,
        total_frames=-1,
        exploration_type=ExplorationType.RANDOM,
    )
    if kind == "single":
        if env is None:
            from sdqn_torchrl.training.env_factory import make_train_env

            env = make_train_env(cfg, cfg.env.num_envs, seed=seed, device=device)
        collector = Collector(
            env,
            policy,
            device=device,
            init_random_frames=init_random_frames,
            auto_register_policy_transforms=False,
            **common,
        )
        return collector
    plain = _plain_config(cfg)
    seeds = worker_seeds(seed, ccfg.num_workers)
    factories = [functools.partial(_env_factory, plain, s, device) for s in seeds]
    # the workers' torch threads: one each unless the run says otherwise
    threads = int(getattr(cfg, "threads", 0) or 1)
    if kind in ("multi_sync", "multi_async"):
        cls = MultiSyncCollector if kind == "multi_sync" else MultiAsyncCollector
        from torchrl.weight_update import SharedMemWeightSyncScheme

        # the policy's tensors reach the spawned workers through shared memory; with the
        # default "file_descriptor" strategy, starting a worker whose policy holds the planner's
        # tables (guided training) fails in Python 3.11's spawn ("bad value(s) in fds_to_keep")
        if torch.multiprocessing.get_sharing_strategy() != "file_system":
            torch.multiprocessing.set_sharing_strategy("file_system")
        return cls(
            factories,
            policy,
            device=device,
            # workers keep a private copy of the weights and take new ones only when the
            # learner pushes them (after each update round), never a half-written step; the
            # push does not wait for the worker's acknowledgment (the next push does)
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True, sync=False)},
            init_random_frames=init_random_frames or None,
            num_sub_threads=threads,
            # the learner keeps its own thread setting (torchrl would otherwise change it)
            num_threads=torch.get_num_threads(),
            auto_register_policy_transforms=False,
            **common,
        )
    from torchrl.collectors.distributed import DistributedCollector

    if ccfg.launcher == "mp":
        # loopback only: torchrl's mp launcher binds rank 0 to "localhost"
        os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    return DistributedCollector(
        factories,
        policy,
        frames_per_batch=fpb,
        # endless (the training loop stops it); DistributedCollector's loop reads -1 as "done"
        total_frames=2**62,
        exploration_type=ExplorationType.RANDOM,
        collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False},
        sync=bool(ccfg.sync),
        backend=ccfg.backend,
        launcher=ccfg.launcher,
        tcp_port=int(ccfg.tcp_port),
        slurm_kwargs=dict(ccfg.slurm) if ccfg.slurm else None,
        # after each batch the learner consumed (push_every: each k-th), its worker gets the
        # current weights before it collects again (torchrl's weight-sync scheme, a gloo send)
        update_interval=push_every(cfg),
        device=device,
    )


def policy_weights(policy: torch.nn.Module) -> TensorDictBase:
    """The policy's parameters and buffers as a TensorDict of the live tensors.

    Built once per collector: it always reads the current values, so :func:`push_weights`
    need not extract them from the module tree at every push.

    Examples:
        >>> weights = policy_weights(torch.nn.Linear(2, 1))
        >>> sorted(weights.keys())
        ['bias', 'weight']
    """
    return TensorDict.from_module(policy)


def push_weights(collector, weights: TensorDictBase | None = None) -> None:
    """Send the learner's policy weights (and buffers: epsilon) to the collector's workers.

    ``single`` shares the module with the learner (nothing to send); the multi-process
    collectors copy ``weights`` (:func:`policy_weights`; ``None``: extracted from the policy)
    into their shared-memory weights; ``distributed`` already sends to each worker before it
    collects its next batch (``update_interval``).
    """
    if isinstance(collector, (MultiSyncCollector, MultiAsyncCollector)):
        collector.update_policy_weights_(weights)
    elif isinstance(collector, Collector):
        collector.update_policy_weights_()
