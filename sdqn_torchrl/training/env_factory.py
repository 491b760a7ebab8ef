"""Build the training / evaluation env of a run from its configuration."""

from __future__ import annotations

from typing import Any

import torch
from torchrl.envs import Compose

from sdqn_torchrl.envs import RMFSEnv, RowMergeTransformedEnv
from sdqn_torchrl.transforms import (
    BinaryMapEncoder,
    CollisionAllowance,
    DistanceShaping,
    SafetyFilter,
    StallLimit,
    StepsSinceGoal,
)
from sdqn_torchrl.transforms.encoding import FLEET_CHANNELS
from sdqn_torchrl.transforms.safety import PIBT_PREFERENCES, PIBT_STRICT_ZONES
from sdqn_torchrl.transforms.step_cost import BusyStepCost, OverridePenalty

__all__ = [
    "EXECUTED_ACTION",
    "make_env",
    "make_eval_env",
    "make_train_env",
    "observation_channels",
    "pibt_options",
    "replay_action_key",
    "training_shield",
]

#: where a training shield writes the action it executed (``SafetyFilter(executed_action_key=)``)
EXECUTED_ACTION = ("agents", "executed_action")


def training_shield(algo: Any) -> str:
    """The training shield of ``algo`` (``algo.shield``; ``"none"`` for an algorithm without
    the key).

    Examples:
        >>> from sdqn_torchrl.config import A2CConfig, QMIXConfig
        >>> training_shield(QMIXConfig(shield="pibt")), training_shield(A2CConfig())
        ('pibt', 'none')
    """
    return str(getattr(algo, "shield", "none"))


def replay_action_key(algo: Any) -> tuple[str, str] | None:
    """Where a learner reads the action it trains on: :data:`EXECUTED_ACTION` of the step's
    ``"next"`` when a training shield runs with ``algo.shield_action=executed``; ``None``
    (the policy's own ``("agents", "action")``) otherwise.

    Examples:
        >>> from sdqn_torchrl.config import DDQNConfig, MAPPOConfig
        >>> replay_action_key(MAPPOConfig(shield="pibt"))
        ('agents', 'executed_action')
        >>> replay_action_key(DDQNConfig(shield="pibt", shield_action="proposal")) is None
        True
        >>> replay_action_key(DDQNConfig()) is None
        True
    """
    if training_shield(algo) == "none":
        return None
    return (
        EXECUTED_ACTION if str(getattr(algo, "shield_action", "executed")) == "executed" else None
    )


def pibt_options(cfg: Any) -> dict:
    """The PIBT shield's mode, stall fallback, zone strictness and preference order of ``cfg.eval``.

    Configs written before these options existed get the shield's defaults.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> pibt_options(TrainConfig())["pibt_mode"]
        'minimal'
    """
    ev = cfg.eval
    strict = getattr(ev, "pibt_strict_zones", True)
    if strict not in PIBT_STRICT_ZONES:
        raise ValueError(
            f"eval.pibt_strict_zones must be true, false or after_stall, got {strict!r}"
        )
    preference = getattr(ev, "pibt_preference", "values")
    if preference not in PIBT_PREFERENCES:
        raise ValueError(
            f"eval.pibt_preference must be one of {list(PIBT_PREFERENCES)}, got {preference!r}"
        )
    return {
        "pibt_mode": getattr(ev, "pibt_mode", "minimal"),
        "pibt_stall_fallback": getattr(ev, "pibt_stall_fallback", 16),
        "pibt_strict_zones": strict,
        "pibt_preference": preference,
    }


def observation_channels(cfg: Any) -> int:
    """Number of planes the encoder of ``cfg`` produces (the Q-network's ``in_channels``)."""
    channels = list(cfg.encoder.channels)
    switches = ("pod_map", *FLEET_CHANNELS)
    return len(channels) + sum(
        bool(getattr(cfg.encoder, name, False)) and name not in channels for name in switches
    )


def make_env(
    cfg: Any,
    batch_size: int,
    seed: int,
    *,
    collision_limit: bool = True,
    shaping: bool | None = None,
    safety_filter: bool = False,
    device: str | torch.device | None = None,
    max_steps: int | None = None,
    shield: str = "none",
    step_cost: float = 0.0,
    override_penalty: float = 0.0,
) -> RowMergeTransformedEnv:
    """``RMFSEnv`` + ``CollisionAllowance`` + ``DistanceShaping`` + ``BinaryMapEncoder`` (+ filter).

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or an object with the same fields).
        batch_size: parallel warehouses.
        seed: the env's seed.
        collision_limit: add :class:`CollisionAllowance` (training); evaluation runs without it
            and counts collisions instead.
        shaping: add :class:`DistanceShaping` (default: ``cfg.shaping.enabled``).
        safety_filter: add :class:`SafetyFilter` (deployment).
        device: env device (default: ``cfg.device``).
        max_steps: override ``cfg.env.max_steps``.
        shield: a training shield (``"stay"``, ``"best_safe"``, ``"pibt"``; ``"none"``: off):
            a :class:`SafetyFilter` that writes its executed action to :data:`EXECUTED_ACTION`
            (shielded RL, :func:`make_train_env`). Exclusive with ``safety_filter``.
        step_cost: :class:`BusyStepCost` of each busy-AGV action (0: off).
        override_penalty: :class:`OverridePenalty` per overridden agent-step (0: off; needs a
            shield).

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> env = make_env(TrainConfig(), batch_size=2, seed=0)
        >>> env.reset()["agents", "observation"].shape
        torch.Size([2, 1, 5, 16, 16])
    """
    device = device if device is not None else cfg.device
    base = RMFSEnv(
        cfg.env.layout,
        num_agvs=cfg.env.num_agvs,
        batch_size=[batch_size],
        device=device,
        max_steps=max_steps if max_steps is not None else cfg.env.max_steps,
        num_actions=cfg.env.num_actions,
        goal_reward=cfg.env.goal_reward,
        collision_reward=cfg.env.collision_reward,
        station_assignment=cfg.env.station_assignment,
        mask_stranding=cfg.env.mask_stranding,
        seed=seed,
    )
    transforms = []
    shield = str(shield)
    if shield != "none":
        if cfg.env.num_actions != 5:
            raise ValueError(
                f"a training shield (algo.shield={shield}) executes 'stay' when it changes a "
                f"move, so the network needs it: set env.num_actions=5 (got "
                f"{cfg.env.num_actions})."
            )
        if safety_filter:
            raise ValueError(
                "make_env: pass either safety_filter=True (the evaluation filter) or a training "
                f"shield={shield!r}, not both."
            )
        transforms.append(
            SafetyFilter(
                fallback=shield,
                pibt_age_fallback=cfg.eval.pibt_age_fallback,
                pibt_seed=seed,
                layout=base.layout,
                executed_action_key=EXECUTED_ACTION,
                **(pibt_options(cfg) if shield == "pibt" else {}),
            )
        )
    elif override_penalty:
        raise ValueError(
            "algo.override_penalty needs a training shield: set algo.shield=pibt (or stay, "
            "best_safe), or algo.override_penalty=0."
        )
    if safety_filter:
        transforms.append(
            SafetyFilter(
                fallback=cfg.eval.safety_fallback,
                pibt_age_fallback=cfg.eval.pibt_age_fallback,
                pibt_seed=seed,
                layout=base.layout,
                **pibt_options(cfg),
            )
        )
    if collision_limit:
        transforms.append(CollisionAllowance(cfg.collision.limit, penalty=cfg.collision.penalty))
        if cfg.stall.steps > 0:
            transforms.append(StallLimit(cfg.stall.steps))
    if cfg.shaping.enabled if shaping is None else shaping:
        fields = None
        if cfg.shaping.distance == "path":
            fields = [
                base.layout.distance_fields(loaded=False).to(device),
                base.layout.distance_fields(loaded=True).to(device),
            ]
        elif cfg.shaping.distance != "manhattan":
            raise ValueError(
                f"shaping.distance must be 'manhattan' or 'path', got {cfg.shaping.distance!r}"
            )
        transforms.append(
            DistanceShaping(
                revisit=cfg.shaping.revisit,
                closer=cfg.shaping.closer,
                same=cfg.shaping.same,
                farther=cfg.shaping.farther,
                distance_fields=fields,
            )
        )
    if step_cost:
        transforms.append(BusyStepCost(step_cost))
    if override_penalty:
        transforms.append(OverridePenalty(override_penalty))
    fleet = {name: bool(getattr(cfg.encoder, name, False)) for name in FLEET_CHANNELS}
    if fleet["higher_priority"] or "higher_priority" in cfg.encoder.channels:
        transforms.append(StepsSinceGoal())  # the priority plane's per-agent age
    transforms.append(
        BinaryMapEncoder(
            base.layout.shape,
            channels=list(cfg.encoder.channels),
            pod_map=cfg.encoder.pod_map,
            dtype=torch.bool,
            **fleet,
        )
    )
    # row-wise partial-reset merges: the collision limit resets some warehouse almost every step
    return RowMergeTransformedEnv(base, Compose(*transforms))


def make_train_env(
    cfg: Any, batch_size: int, seed: int, *, device: str | torch.device | None = None
) -> RowMergeTransformedEnv:
    """The training env of a run: :func:`make_env` with the run's training shield and
    reward terms (``algo.shield``, ``algo.step_cost``, ``algo.override_penalty``; algorithms
    without these keys get none).

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> cfg = TrainConfig()
        >>> cfg.env.num_agvs, cfg.algo.shield, cfg.algo.step_cost = 4, "pibt", 0.01
        >>> env = make_train_env(cfg, batch_size=2, seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "agents", "executed_action"].shape
        torch.Size([2, 3, 4])
    """
    algo = cfg.algo
    return make_env(
        cfg,
        batch_size,
        seed,
        device=device,
        shield=training_shield(algo),
        step_cost=float(getattr(algo, "step_cost", 0.0)),
        override_penalty=float(getattr(algo, "override_penalty", 0.0)),
    )


def make_eval_env(
    cfg: Any,
    *,
    safety_filter: bool | None = None,
    device: str | torch.device | None = None,
    stream: str = "validation",
) -> RowMergeTransformedEnv:
    """The evaluation env of a job stream: no collision limit and no shaping (collisions are
    counted, not ended on), the safety filter if asked (default: ``cfg.eval.safety_filter``).

    ``stream="validation"`` (default): ``cfg.eval.jobs`` jobs of base seed
    ``cfg.eval.validation_seed``, the jobs every selection decision is made on.
    ``stream="test"``: ``cfg.eval.test_jobs`` jobs of base seed ``cfg.eval.test_seed``, for
    reported numbers only. Seeds: :func:`sdqn_torchrl.streams.eval_stream`. The env's
    ``job_stream`` attribute is ``(stream, env seed)``: pass the seed to
    ``evaluate_policy(seed=...)`` so every evaluation replays the same jobs.
    """
    from sdqn_torchrl.streams import eval_stream

    seed, jobs = eval_stream(cfg, stream)
    env = make_env(
        cfg,
        jobs,
        seed=seed,
        collision_limit=False,
        shaping=False,
        safety_filter=cfg.eval.safety_filter if safety_filter is None else safety_filter,
        device=device,
        max_steps=cfg.eval.max_steps,
    )
    env.job_stream = (stream, seed)
    return env
