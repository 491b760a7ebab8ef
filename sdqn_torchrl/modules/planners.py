"""Planners: the vectorised shortest-path policy, and :func:`make_planner` for every planner by name.

``make_planner("shortest_path" | "pibt" | "token_passing" | "token_passing_zones", layout,
**kwargs)`` imports the planner's module only when it is asked for (``pibt`` and
``token_passing`` live in their own modules, which an installation may not have yet). A name may
be a planner class with preset arguments (:data:`PLANNER_KWARGS`): ``token_passing_zones`` is
token passing that also plans with the PIBT shield's dead-end-zone rule, so its plans pass the
strict shield unchanged.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl._moves import STAY, action_deltas, resolve_conflicts
from sdqn_torchrl._phases import PHASE_IDLE
from sdqn_torchrl.envs.layout import WarehouseLayout

__all__ = ["PLANNERS", "PLANNER_KWARGS", "ShortestPathPolicy", "make_planner", "planner_class"]

#: Planner name -> ``"module:Class"``, imported lazily by :func:`make_planner`.
PLANNERS: dict[str, str] = {
    "shortest_path": "sdqn_torchrl.modules.planners:ShortestPathPolicy",
    "pibt": "sdqn_torchrl.modules.pibt:PIBTPolicy",
    "token_passing": "sdqn_torchrl.modules.token_passing:TokenPassingPolicy",
    "token_passing_zones": "sdqn_torchrl.modules.token_passing:TokenPassingPolicy",
}

#: Planner name -> arguments :func:`make_planner` passes before the caller's own (which win).
PLANNER_KWARGS: dict[str, dict] = {
    "token_passing_zones": {"zone_rule": True},
}


def make_planner(name: str, layout: str | WarehouseLayout, **kwargs) -> TensorDictModuleBase:
    """The planner ``name`` for ``layout``: a module writing ``("agents", "action")``.

    Args:
        name: a key of :data:`PLANNERS` (``shortest_path``, ``pibt``, ``token_passing``,
            ``token_passing_zones``).
        layout: the warehouse (name, path or :class:`WarehouseLayout`).
        **kwargs: the planner class's own arguments (e.g. ``seed=``, ``device=``); they
            override the name's presets in :data:`PLANNER_KWARGS`.

    Raises:
        ValueError: unknown name, or a planner whose module this installation does not have.

    Examples:
        >>> planner = make_planner("shortest_path", "paper", seed=0)
        >>> type(planner).__name__
        'ShortestPathPolicy'
    """
    return planner_class(name)(layout, **{**PLANNER_KWARGS.get(name, {}), **kwargs})


def planner_class(name: str) -> type:
    """The class of planner ``name`` (imports its module; see :func:`make_planner`)."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {sorted(PLANNERS)}")
    module_name, class_name = PLANNERS[name].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name:  # the planner's module exists but one of its imports fails
            raise
        available = [n for n, target in PLANNERS.items() if _importable(target)]
        raise ValueError(
            f"planner {name!r} needs {module_name} ({class_name}), which this installation of "
            f"sdqn_torchrl does not have; available planners: {available}"
        ) from err
    return getattr(module, class_name)


def _importable(target: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(target.split(":")[0]) is not None


_NestedKey = str | tuple[str, ...]


class ShortestPathPolicy(TensorDictModuleBase):
    """Follow the BFS distance field to each agent's target; wait when the next cell is taken.

    Distance fields are computed once per layout for both movement rules (unloaded AGVs may
    drive under pods, loaded ones only use aisles and their target, see
    :meth:`WarehouseLayout.distance_fields`). Each step, every agent takes the move that
    decreases its distance (ties: up, right, down, left). If that cell is occupied it takes
    another shortest move if one is free, otherwise it waits ("stay"); with probability
    ``detour_prob`` a waiting agent takes a random free move instead, which breaks the head-on
    deadlocks of one-cell aisles. Conflicts among the chosen moves are resolved by agent index
    (lower goes first), so the policy itself never collides. Idle agents (no task left) stay.

    Everything is batched: ``[*B, A]`` agents in one tensor program, any device.

    Args:
        layout: the warehouse (name, path or :class:`WarehouseLayout`).
        detour_prob: probability that a blocked agent takes a random free move.
        seed: seed of the policy's own generator (detours).
        device: where the distance tables live.
        in_keys / out_key: the env's key names (defaults: :class:`~sdqn_torchrl.envs.RMFSEnv`).

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=1, seed=0, max_steps=200)
        >>> policy = ShortestPathPolicy(env.layout)
        >>> td = env.rollout(200, policy, break_when_any_done=False)
        >>> bool(td["next", "agents", "collision"].any())
        False
    """

    def __init__(
        self,
        layout: str | WarehouseLayout = "paper",
        detour_prob: float = 0.25,
        seed: int = 0,
        device: torch.device | str = "cpu",
        position_key: _NestedKey = ("agents", "position"),
        target_key: _NestedKey = ("agents", "target"),
        loaded_key: _NestedKey = ("agents", "loaded"),
        mask_key: _NestedKey = ("agents", "action_mask"),
        phase_key: _NestedKey = ("agents", "phase"),
        out_key: _NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        self.layout = WarehouseLayout.load(layout)
        if not 0.0 <= detour_prob <= 1.0:
            raise ValueError(f"detour_prob must be in [0, 1], got {detour_prob}")
        self.detour_prob = float(detour_prob)
        height, width = self.layout.shape
        cells = height * width
        tables = torch.stack(
            [
                self.layout.distance_fields(loaded=flag).reshape(cells, cells)
                for flag in (False, True)
            ]
        )
        self.register_buffer("distance", tables.to(device))  # [2, target, cell]
        passable = torch.stack([self.layout.passable(loaded=flag) for flag in (False, True)])
        self.register_buffer("passable", passable.reshape(2, cells).to(device))
        self.register_buffer("deltas", action_deltas(device))
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)
        self.position_key, self.target_key, self.loaded_key = position_key, target_key, loaded_key
        self.mask_key, self.phase_key, self.out_key = mask_key, phase_key, out_key
        self.in_keys: Sequence[_NestedKey] = [
            position_key,
            target_key,
            loaded_key,
            mask_key,
            phase_key,
        ]
        self.out_keys: Sequence[_NestedKey] = [out_key]

    def shortest_moves(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[..., A, 4]`` bool: the moves (up, right, down, left) that start a shortest path.

        Ignores other AGVs. Every such move brings the agent one step closer, so a policy that
        always takes one of them cannot loop: imitation losses can accept any of them.
        """
        height, width = self.layout.shape
        pos = tensordict.get(self.position_key)
        target = tensordict.get(self.target_key)
        loaded = tensordict.get(self.loaded_key).reshape(pos.shape[:-1]).long()
        cells = pos.unsqueeze(-2) + self.deltas[:STAY]  # [..., A, 4, 2]
        inside = (
            (cells[..., 0] >= 0)
            & (cells[..., 0] < height)
            & (cells[..., 1] >= 0)
            & (cells[..., 1] < width)
        )
        cell_idx = cells[..., 0].clamp(0, height - 1) * width + cells[..., 1].clamp(0, width - 1)
        target_idx = (target[..., 0] * width + target[..., 1]).unsqueeze(-1).expand_as(cell_idx)
        load_idx = loaded.unsqueeze(-1).expand_as(cell_idx)
        enterable = inside & (self.passable[load_idx, cell_idx] | (cell_idx == target_idx))
        dist = torch.where(enterable, self.distance[load_idx, target_idx, cell_idx], 1 << 30)
        best = dist.amin(-1, keepdim=True)
        return (dist == best) & (best < (1 << 30))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pos = tensordict.get(self.position_key)
        mask = tensordict.get(self.mask_key)
        idle = tensordict.get(self.phase_key).reshape(pos.shape[:-1]) == PHASE_IDLE
        shortest = self.shortest_moves(tensordict)
        free = mask[..., :STAY]
        free_shortest = shortest & free
        action = torch.where(
            free_shortest.any(-1),
            free_shortest.float().argmax(-1),
            torch.full(shortest.shape[:-1], STAY, dtype=torch.int64, device=pos.device),
        )
        blocked = ~free_shortest.any(-1) & shortest.any(-1)
        if self.detour_prob > 0:
            detour = blocked & (
                torch.rand(blocked.shape, generator=self.generator, device=blocked.device)
                < self.detour_prob
            )
            noise = torch.rand(free.shape, generator=self.generator, device=free.device)
            random_free = torch.where(free, noise, -1.0).argmax(-1)
            action = torch.where(detour & free.any(-1), random_free, action)
        action = torch.where(idle, STAY, action)
        # resolve conflicts among the chosen moves by agent index: the policy never collides
        desired = pos + self.deltas[action]
        moving = resolve_conflicts(pos, desired, action != STAY, priority=True)
        action = torch.where(moving, action, STAY)
        tensordict.set(self.out_key, action)
        return tensordict
