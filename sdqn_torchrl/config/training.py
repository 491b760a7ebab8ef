"""Schemas of the training run"s machinery: evaluation, logging, frame collection."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["EvalConfig", "LoggerConfig", "CollectorConfig"]


@dataclass
class EvalConfig:
    """Greedy evaluation on fresh jobs: validation jobs decide, test jobs report.

    Job streams (``sdqn_torchrl/streams.py``): the validation jobs (``jobs`` of them, base seed
    ``validation_seed``) are the periodic evaluation of ``eval.csv`` every ``every_frames``
    frames and every decision taken on job metrics (keep-best ``policy_best.pt``, stopping
    behaviour cloning); the test jobs (``test_jobs``, base seed ``test_seed``) are used only for
    reported numbers (``sdqn-eval``, the pipeline's evaluate stage). ``seed`` is the removed
    single seed of both: setting it fails with a message naming the two keys.
    """

    every_frames: int = 20_000
    jobs: int = 5  # validation jobs (parallel warehouses)
    test_jobs: int = 10  # test jobs of the reported numbers
    # A job stops at whichever cap comes first: max_steps env steps, or max_agent_actions
    # actions summed over the AGVs that have a task (the paper's action length; its unfinished
    # 8-AGV run stops at ~18,000 of them, whatever the fleet size). null: no agent-action cap.
    max_steps: int = 8_000
    max_agent_actions: int | None = 18_000
    validation_seed: int = 12_345
    test_seed: int = 54_321
    seed: int | None = None  # removed (selected and reported on the same jobs): an error if set
    safety_filter: bool = False
    # what replaces a colliding move: "stay" (the paper), "best_safe" (best safe action) or
    # "pibt" (the CS-PIBT shield: PIBT with the network's action values as preferences)
    safety_fallback: str = "stay"
    # sdqn-eval: with a list, every policy is evaluated behind each of these shields ("stay",
    # "best_safe", "pibt" = with pibt_age_fallback, "pibt:K" / "pibt:none" = that K) into
    # shields.json / shields.md, with the override rate per busy agent-step
    shields: list[str] = field(default_factory=list)
    # with safety_fallback=pibt: an agent this many steps past its last goal uses PIBT's
    # distance order and top priority (null: off; fires on long legs too, see pibt_stall_fallback)
    pibt_age_fallback: int | None = None
    # torch intra-op threads of every evaluation rollout (a few warehouses per step: one thread
    # is as fast as two on an idle machine and does not stall when another process shares the
    # cores); null: the run's `threads`
    threads: int | None = 1
    # with safety_fallback=pibt: "minimal" (a joint proposal that is already safe is executed
    # unchanged, PIBT plans only where it is not) or "replan" (PIBT plans every step)
    pibt_mode: str = "minimal"
    # with safety_fallback=pibt: an agent whose distance-to-go has not improved for this many
    # steps uses PIBT's distance order and top priority until its next goal (null: off)
    pibt_stall_fallback: int | None = 16
    # with pibt_mode=minimal: a proposal must also keep the dead-end-zone rule to be executed
    # unchanged (true); false: only PIBT's own moves keep it (no completeness argument then);
    # after_stall: trusted until an AGV of the env stalls, strict for the rest of the job (a typed
    # bool | str union is not expressible in OmegaConf, hence Any; SafetyFilter checks it)
    pibt_strict_zones: Any = True
    # with safety_fallback=pibt: "values" (candidates ordered by the network's action values) or
    # "distance_first" (distance-to-go first, the values only break ties: PIBT with the
    # network's tie-breaks)
    pibt_preference: str = "values"
    output_suffix: str = ""  # sdqn-eval writes evaluation<suffix>.json / shields<suffix>.json, .md


@dataclass
class LoggerConfig:
    """TorchRL logger: ``csv`` (default), ``tensorboard``, ``wandb`` or ``none``."""

    backend: str = "csv"
    project: str = "sdqn-torchrl"
    log_every_frames: int = 2_000


@dataclass
class CollectorConfig:
    """Where training frames are collected (``training/collectors.py``; ``conf/collector/``).

    ``name``: ``single`` (torchrl ``Collector`` in the learner's process), ``multi_sync`` /
    ``multi_async`` (``MultiSyncCollector`` / ``MultiAsyncCollector``: ``num_workers`` worker
    processes, each with its own ``env.num_envs`` warehouses) or ``distributed``
    (``DistributedCollector``: ``num_workers`` nodes over torch.distributed, ``backend``,
    ``launcher`` ``mp`` (local processes) | ``submitit`` (SLURM, executor parameters in
    ``slurm``) | ``submitit_delayed``, rank 0 listening on ``tcp_port``; ``sync``: each batch
    stacks ``frames_per_batch / num_workers`` frames of every node (default; ``false``:
    first-come-first-served batches, where torchrl 0.15 always serves the lowest ready rank
    first, so a learner slower than one node's collection keeps taking that node's batches).
    ``push_every``: send the policy's weights to the workers after every this many batches
    (default 1: after every update round; ``k > 1`` saves learner CPU at the price of workers
    acting with weights up to ``k`` rounds old, see ``collectors.push_every``).
    """

    name: str = "single"
    num_workers: int = 1
    backend: str = "gloo"
    launcher: str = "mp"
    tcp_port: int = 10_003
    sync: bool = True
    slurm: dict[str, Any] = field(default_factory=dict)
    push_every: int = 1
