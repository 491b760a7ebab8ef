"""Schemas of what a run learns on: the warehouse, the episode rules, the observation, the network."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "EnvConfig",
    "CollisionConfig",
    "StallConfig",
    "ShapingConfig",
    "EncoderConfig",
    "ModelConfig",
]


@dataclass
class EnvConfig:
    """The warehouse (:class:`~sdqn_torchrl.envs.RMFSEnv`)."""

    layout: str = "paper"
    num_agvs: int = 1
    num_envs: int = 16  # parallel warehouses collected from
    max_steps: int = 18_000
    num_actions: int = 5  # 4: no "stay" (the paper's single-AGV setting)
    goal_reward: float = 1.0
    collision_reward: float = -1.0
    station_assignment: str = "random"
    # mask moves that strand a loaded AGV (its target unreachable): our extension of the paper
    mask_stranding: bool = True


@dataclass
class CollisionConfig:
    """Collision-allowing exploration (:class:`~sdqn_torchrl.transforms.CollisionAllowance`)."""

    limit: int = 40  # the paper's CL
    penalty: float | None = None


@dataclass
class StallConfig:
    """Training-time truncation of episodes without progress (:class:`~sdqn_torchrl.transforms.StallLimit`)."""

    steps: int = 0  # steps without any leg target reached before truncation; 0 = off (paper)


@dataclass
class ShapingConfig:
    """Distance shaping (:class:`~sdqn_torchrl.transforms.DistanceShaping`), the paper's eq. 2."""

    enabled: bool = True
    revisit: float = -0.5
    closer: float = 0.1
    same: float = -0.1
    farther: float = -0.2
    distance: str = "manhattan"  # or "path": the layout's true shortest-path length


@dataclass
class EncoderConfig:
    """The binary state planes (:class:`~sdqn_torchrl.transforms.BinaryMapEncoder`)."""

    channels: list[str] = field(
        default_factory=lambda: ["position", "last_position", "target", "loaded", "others"]
    )
    pod_map: bool = False  # extra plane with the pods on their spots (off in the paper)
    # fleet planes (off in the paper; BinaryMapEncoder.FLEET_CHANNELS), appended after pod_map
    others_loaded: bool = False  # cells of the other loaded AGVs
    others_targets: bool = False  # targets of the other busy AGVs
    higher_priority: bool = False  # other busy AGVs with more steps since their last goal


@dataclass
class ModelConfig:
    """The network: ``paper_qnet`` (Table I) or ``dueling_qnet``."""

    name: str = "paper_qnet"
    bias: bool = True
    init: str = "kaiming"  # "default": PyTorch's init (the sparse-input trap, see PaperQNet)
    # stages (sdqn-eval, sdqn-rollout, ...) may load a network trained on another grid: the
    # paper network's weights are grid-independent (last pooling = (H/4, W/4), then 1x1 convs),
    # so e.g. a 16x16 policy runs on `large` (32x32). Off: a grid mismatch is an error
    grid_transfer: bool = False
