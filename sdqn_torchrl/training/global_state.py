"""The warehouse's global state for centralised learners: agent-ordered planes of the full map.

QMIX's mixer and MAPPO's centralised critic see the whole warehouse, not one AGV's view. The
state is rendered from the env's compact entries (the AGVs' ``("agents", "position" | "target" |
"loaded" | "phase")`` and the root ``"pod_map"``), the same entries the
:class:`~sdqn_torchrl.transforms.BinaryMapEncoder` renders the per-agent planes from, as one
boolean tensor ``[*B, 3 * A + 1, H, W]`` per warehouse:

* for every AGV ``i`` in agent order, three one-hot planes: channel ``3 i`` its cell, ``3 i + 1``
  its target (empty while the AGV is idle: an idle AGV's target is its own cell and means no
  task), ``3 i + 2`` its cell again while it carries a pod (empty otherwise);
* the last channel: the pod map (the storage spots that hold their pod right now).

The planes are agent-ordered, unlike the per-agent ``"others"`` plane, so a consumer can tell which
AGV is where and heading to which target (QMIX's hypernetwork weights each AGV's value by its
index). The layout's fixed cells (walls, stations, storage spots) are the same in every state of
a layout and are left out: they carry no information for a network trained on one layout; the
pod map is the part of the layout that moves. Flattened, the state has ``(3 A + 1) H W`` values
(1,792 for 2 AGVs on the paper's 16x16 map).

Examples:
    >>> import torch
    >>> position = torch.tensor([[[0, 0], [1, 2]]])  # one warehouse, 2 AGVs
    >>> target = torch.tensor([[[3, 3], [1, 2]]])
    >>> loaded = torch.tensor([[[True], [False]]])
    >>> phase = torch.tensor([[[1], [3]]])  # AGV 1 is idle
    >>> state = warehouse_state(position, target, loaded, phase, torch.zeros(1, 4, 4, dtype=torch.bool))
    >>> state.shape, state.sum((-1, -2)).tolist()
    (torch.Size([1, 7, 4, 4]), [[1, 1, 1, 1, 0, 0, 0]])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["STATE", "add_global_state", "state_channels", "warehouse_state"]

#: where the global state lives: the root of the warehouse's tensordict (torchrl's ``QMixer``
#: examples read ``"state"`` there too)
STATE = "state"

_PLANES_PER_AGENT = 3  # cell, target, cell-while-loaded


def state_channels(num_agvs: int) -> int:
    """Channels of :func:`warehouse_state` for ``num_agvs`` AGVs: three per AGV plus the pod map.

    Examples:
        >>> state_channels(2)
        7
    """
    if num_agvs < 1:
        raise ValueError(f"env.num_agvs must be >= 1 for a global state, got {num_agvs}")
    return _PLANES_PER_AGENT * num_agvs + 1


def warehouse_state(
    position: torch.Tensor,
    target: torch.Tensor,
    loaded: torch.Tensor,
    phase: torch.Tensor,
    pod_map: torch.Tensor,
) -> torch.Tensor:
    """Render the global state ``[*B, 3 A + 1, H, W]`` (bool) of each warehouse.

    One scatter over every warehouse and AGV at once, no loop.

    Args:
        position, target: int64 ``[*B, A, 2]`` ``(row, col)`` of each AGV.
        loaded: bool ``[*B, A, 1]`` (or ``[*B, A]``): the AGV carries a pod.
        phase: int64 ``[*B, A, 1]`` (or ``[*B, A]``): the AGV's task phase (idle: no target plane).
        pod_map: bool ``[*B, H, W]``.
    """
    *batch, agents, _ = position.shape
    height, width = pod_map.shape[-2:]
    cells = height * width

    def index(rc: torch.Tensor) -> torch.Tensor:
        return rc[..., 0] * width + rc[..., 1]  # [*B, A]

    loaded = loaded.reshape(*batch, agents).bool()
    busy = phase.reshape(*batch, agents) != PHASE_IDLE
    at = torch.stack([index(position), index(target), index(position)], -1)  # [*B, A, 3]
    on = torch.stack([torch.ones_like(busy), busy, loaded], -1)
    planes = torch.zeros(
        *batch, agents, _PLANES_PER_AGENT, cells, dtype=torch.bool, device=on.device
    )
    planes.scatter_(-1, at.unsqueeze(-1), on.unsqueeze(-1))
    planes = planes.reshape(*batch, agents * _PLANES_PER_AGENT, height, width)
    return torch.cat([planes, pod_map.bool().unsqueeze(-3)], dim=-3)


def _state_of(td: TensorDictBase) -> torch.Tensor:
    agents = td.get("agents")
    return warehouse_state(
        agents.get("position"),
        agents.get("target"),
        agents.get("loaded"),
        agents.get("phase"),
        td.get("pod_map"),
    )


def add_global_state(batch: TensorDictBase) -> TensorDictBase:
    """Write :func:`warehouse_state` to ``"state"`` and ``("next", "state")`` of ``batch``, in place.

    ``batch`` is any env output with the compact entries (a rollout, a collector batch); the
    state of ``"next"`` is rendered when ``batch`` has a ``"next"`` entry.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> cfg = TrainConfig()
        >>> cfg.env.num_agvs = 2
        >>> batch = add_global_state(make_env(cfg, batch_size=3, seed=0).rollout(4))
        >>> batch["state"].shape, batch["next", "state"].shape
        (torch.Size([3, 4, 7, 16, 16]), torch.Size([3, 4, 7, 16, 16]))
    """
    batch.set(STATE, _state_of(batch))
    if "next" in batch.keys():
        batch.set(("next", STATE), _state_of(batch.get("next")))
    return batch
