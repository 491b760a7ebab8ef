"""PIBT with the RMFS rules as a policy: the multi-AGV planner that finishes every job."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl._pibt import PIBTPlanner
from sdqn_torchrl.envs.layout import WarehouseLayout

__all__ = ["PIBTPolicy"]

_NestedKey = str | tuple[str, ...]


class PIBTPolicy(TensorDictModuleBase):
    """Priority inheritance with backtracking plus the two RMFS rules (no stranding, dead-end zones).

    Each step plans one move for every AGV of every warehouse in the batch with the compiled
    kernel of :mod:`sdqn_torchrl._pibt`: agents by decreasing priority (steps since their last
    goal; loaded AGVs inside a dead-end zone first; idle ones last), each takes its free move of
    least distance-to-go, pushing unplanned agents out of the way and backtracking when they
    cannot move. A loaded AGV never steps where its target becomes unreachable, and a dead-end
    zone (a one-lane corridor ending in a station, or a pocket) holds at most one loaded AGV.
    The joint move never collides under :class:`~sdqn_torchrl.envs.RMFSEnv`'s rules; on the
    shipped layouts it finishes every job with any fleet size (see ``results/pibt_jobs.md``).

    **State.** The policy keeps per-env priorities across calls (see
    :class:`~sdqn_torchrl._pibt.PIBTPlanner`): an env whose ``job_steps`` is 0 starts afresh (so
    partial resets work), an agent whose ``goal_reached`` flag is set restarts its count. It acts
    from any state; when it labels states that are not one trajectory (DAgger), call
    :meth:`reset_state` between streams, or accept that priorities carry over.

    Args:
        layout: the warehouse (name, path or :class:`WarehouseLayout`); any valid layout.
        seed: seed of the priority offsets and tie breaks (deterministic given the seed).
        device: accepted for symmetry with the other planners (the kernel runs on the CPU; the
            actions are returned on the input's device).
        position_key, target_key, loaded_key, phase_key, goal_key, job_steps_key, out_key: the
            env's key names (defaults: :class:`~sdqn_torchrl.envs.RMFSEnv`).

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0, max_steps=100)
        >>> policy = PIBTPolicy(env.layout, seed=0)
        >>> td = env.rollout(100, policy, break_when_any_done=False)
        >>> bool(td["next", "agents", "collision"].any())
        False
    """

    def __init__(
        self,
        layout: str | WarehouseLayout = "paper",
        seed: int = 0,
        device: torch.device | str = "cpu",
        position_key: _NestedKey = ("agents", "position"),
        target_key: _NestedKey = ("agents", "target"),
        loaded_key: _NestedKey = ("agents", "loaded"),
        phase_key: _NestedKey = ("agents", "phase"),
        goal_key: _NestedKey = ("agents", "goal_reached"),
        job_steps_key: _NestedKey = "job_steps",
        out_key: _NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        self.layout = WarehouseLayout.load(layout)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.planner = PIBTPlanner(self.layout, seed=self.seed)
        self.position_key, self.target_key, self.loaded_key = position_key, target_key, loaded_key
        self.phase_key, self.goal_key, self.job_steps_key = phase_key, goal_key, job_steps_key
        self.out_key = out_key
        self.in_keys: Sequence[_NestedKey] = [
            position_key,
            target_key,
            loaded_key,
            phase_key,
            goal_key,
            job_steps_key,
        ]
        self.out_keys: Sequence[_NestedKey] = [out_key]

    def reset_state(self) -> None:
        """Forget every env's priorities (the next call starts afresh)."""
        self.planner = PIBTPlanner(self.layout, seed=self.seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.planner(
            tensordict.get(self.position_key),
            tensordict.get(self.target_key),
            tensordict.get(self.loaded_key),
            tensordict.get(self.phase_key),
            tensordict.get(self.goal_key, None),
            tensordict.get(self.job_steps_key, None),
        )
        tensordict.set(self.out_key, action)
        return tensordict
