"""The RMFS warehouse behind the `PettingZoo <https://pettingzoo.farama.org>`_ parallel API.

Needs the optional extra: ``pip install "sdqn-torchrl[pettingzoo]"``. Nothing else in the
package imports this module, so the base install runs without PettingZoo.

The env runs one warehouse of :class:`~sdqn_torchrl.envs.RMFSEnv` through
:class:`~sdqn_torchrl.gym_env.RMFSGymEnv` (the same simulator, the planes of
:class:`~sdqn_torchrl.transforms.BinaryMapEncoder` and the same job metrics) and hands every AGV
its own slice: one encoding per step for the whole fleet, the per-agent dicts are views of it.
TorchRL users do not need it (``RMFSEnv`` is batched and native); it is the door for PettingZoo
users and libraries, and torchrl's ``PettingZooWrapper`` runs it too. It is the one module of
``envs`` that builds on a higher layer (``gym_env``), which is why ``envs`` does not import it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

try:
    from pettingzoo import ParallelEnv
except ImportError as err:  # the extra is optional: say how to get it
    raise ImportError(
        "sdqn_torchrl.envs.pettingzoo needs PettingZoo, which the base install does not "
        "include: pip install 'sdqn-torchrl[pettingzoo]'"
    ) from err

from sdqn_torchrl.envs.layout import WarehouseLayout
from sdqn_torchrl.gym_env import _PAPER_CHANNELS, RMFSGymEnv

__all__ = ["RMFSParallelEnv", "parallel_env"]

# the shared job metrics of RMFSGymEnv's info, copied into every agent's info
_JOB_METRICS = (
    "completion_degree",
    "pods_returned",
    "job_steps",
    "action_length",
    "collisions",
    "legs_completed",
    "finished",
)


class RMFSParallelEnv(ParallelEnv):
    """One RMFS warehouse as a PettingZoo ``ParallelEnv``: every AGV is an agent, all move at once.

    **Agents**: ``agv_0 .. agv_{A-1}`` (AGV ``i`` starts on the layout's ``i``-th start cell).
    All of them stay in the episode until it ends, which happens for all at once.

    **Observation** (per agent): ``{"observation": planes, "action_mask": mask}``, the layout
    PettingZoo's own envs use for masked actions. ``planes``: the agent's binary planes of
    :class:`~sdqn_torchrl.transforms.BinaryMapEncoder`, ``Box(0, 1, (C, H, W), uint8)``
    (channels: ``channels``, plus the pod map with ``pod_map=True``); ``mask``:
    ``Box(0, 1, (num_actions,), int8)``, 1 for the moves that are free now (see
    ``("agents", "action_mask")`` of ``RMFSEnv``).

    **Action** (per agent): ``Discrete(num_actions)`` (``0 up, 1 right, 2 down, 3 left, 4
    stay``); ``step`` needs one for every live agent.

    **Reward** (per agent): the AGV's reward of ``RMFSEnv`` (``goal_reward`` at a leg target,
    ``collision_reward`` for a blocked move, else 0).

    **Termination**: every agent is ``terminated`` when the job is done (every pod returned) and
    ``truncated`` after ``max_steps`` steps; then ``agents`` is empty until ``reset``. Reaching a
    leg's target is not a termination in PettingZoo's sense (the AGV drives on to its next leg):
    it is ``info["goal_reached"]``, where ``RMFSEnv`` sets ``("agents", "terminated")``.

    **Info** (per agent): the job metrics so far, shared by all agents (``completion_degree``,
    ``pods_returned``, ``job_steps``, ``action_length``, ``collisions``, ``legs_completed``,
    ``finished``: see :class:`~sdqn_torchrl.gym_env.RMFSGymEnv`), and the agent's own
    ``action_mask`` (as in the observation), ``goal_reached`` and ``collision`` of the step.

    **Seeding**: ``reset(seed=s)`` seeds the simulator's generator as ``RMFSEnv(..., seed=s)``
    does, so both give the same job and the same transitions for the same actions. ``seed`` at
    construction is the seed of the first ``reset()`` without one (``None``: drawn from torch's
    global RNG, as ``RMFSEnv`` does); later resets without a seed continue the stream, so
    ``RMFSParallelEnv(seed=s)`` and ``RMFSEnv(seed=s)`` give the same sequence of jobs.

    Args:
        layout: a shipped layout name (``"paper"``, ``"large"``), a map file or a
            :class:`~sdqn_torchrl.envs.WarehouseLayout`.
        num_agvs: number of AGVs (agents).
        device / max_steps / num_actions / goal_reward / collision_reward /
            station_assignment / seed / mask_stranding: as in ``RMFSEnv``.
        channels: observation planes (names of :data:`sdqn_torchrl.transforms.encoding.CHANNELS`).
        pod_map: add the pod-map plane.
        info_action_mask: also put the mask in every agent's info (PettingZoo's second place for
            it). ``False`` for torchrl's ``PettingZooWrapper``: torchrl 0.15 takes the mask
            from the observation and then fails on the copy left in the info.
        render_mode: ``None`` or ``"rgb_array"``.
        cell_pixels: pixels per cell of ``render()``.

    Examples:
        >>> from sdqn_torchrl.envs.pettingzoo import RMFSParallelEnv
        >>> env = RMFSParallelEnv(num_agvs=8, layout="paper", seed=0)
        >>> obs, infos = env.reset()
        >>> env.agents[:2], obs["agv_0"]["observation"].shape, obs["agv_0"]["action_mask"]
        (['agv_0', 'agv_1'], (5, 16, 16), array([0, 0, 1, 1, 1], dtype=int8))
        >>> actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        >>> obs, rewards, terminations, truncations, infos = env.step(actions)
        >>> infos["agv_3"]["job_steps"], sorted(set(terminations.values()))
        (1, [False])
    """

    metadata = {
        "name": "sdqn_torchrl_rmfs_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        layout: str | Path | WarehouseLayout = "paper",
        num_agvs: int = 1,
        *,
        device: torch.device | str = "cpu",
        max_steps: int = 18_000,
        num_actions: int = 5,
        goal_reward: float = 1.0,
        collision_reward: float = -1.0,
        station_assignment: str = "random",
        seed: int | None = None,
        mask_stranding: bool = True,
        channels: Sequence[str] = _PAPER_CHANNELS,
        pod_map: bool = False,
        info_action_mask: bool = True,
        render_mode: str | None = None,
        cell_pixels: int = 32,
    ) -> None:
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)):
            raise TypeError(f"seed must be an integer or None, got {seed!r}")
        self.warehouse = RMFSGymEnv(
            layout,
            num_agvs=num_agvs,
            max_steps=max_steps,
            num_actions=num_actions,
            goal_reward=goal_reward,
            collision_reward=collision_reward,
            station_assignment=station_assignment,
            mask_stranding=mask_stranding,
            channels=channels,
            pod_map=pod_map,
            observation="planes",
            render_mode=render_mode,
            cell_pixels=cell_pixels,
            device=device,
        )
        self.sim = self.warehouse.sim
        self.layout = self.warehouse.layout
        self.render_mode = render_mode
        self.info_action_mask = bool(info_action_mask)
        self.num_actions = self.sim.num_actions
        # RMFSEnv(seed=None) draws its seed from torch's global RNG: the first reset does too
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._first_seed: int | None = int(seed)
        self._started = False

        self.possible_agents = [f"agv_{i}" for i in range(self.sim.num_agvs)]
        self.agents: list[str] = []
        planes_shape = (self.warehouse.encoder.num_channels, *self.layout.shape)
        # one space object per agent: seeding one agent's space leaves the others' alone
        self.observation_spaces = {
            agent: spaces.Dict(
                {
                    "observation": spaces.Box(0, 1, shape=planes_shape, dtype=np.uint8),
                    "action_mask": spaces.Box(0, 1, shape=(self.num_actions,), dtype=np.int8),
                }
            )
            for agent in self.possible_agents
        }
        self.action_spaces = {
            agent: spaces.Discrete(self.num_actions) for agent in self.possible_agents
        }

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Dict:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """The action space of ``agent`` (the same object on every call)."""
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise KeyError(
                f"unknown agent {agent!r}: the agents are agv_0 .. agv_{self.sim.num_agvs - 1}"
            )
        return agent

    # ------------------------------------------------------------------ helpers
    def _split(
        self, planes: np.ndarray, info: dict[str, Any]
    ) -> tuple[dict[str, dict], dict[str, dict]]:
        """Per-agent observations and infos from the fleet's planes and info (views, no copies)."""
        agents = self.possible_agents
        planes = planes.reshape(len(agents), *planes.shape[-3:])
        mask = info["action_mask"][:, : self.num_actions].astype(np.int8)
        shared = {key: info[key] for key in _JOB_METRICS}
        observations = {
            agent: {"observation": planes[i], "action_mask": mask[i]}
            for i, agent in enumerate(agents)
        }
        goal, collision = info["goal_reached"], info["collision"]
        infos = {
            agent: {**shared, "goal_reached": goal[i], "collision": collision[i]}
            for i, agent in enumerate(agents)
        }
        if self.info_action_mask:
            for agent, agent_mask in zip(agents, mask):
                infos[agent]["action_mask"] = agent_mask
        return observations, infos

    def _actions(self, actions: dict[str, Any]) -> np.ndarray:
        """The fleet's action vector from the per-agent dict (every live agent, nothing else)."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict agent -> action (agv_0 .. "
                f"agv_{self.sim.num_agvs - 1}), got {type(actions).__name__}"
            )
        missing = [agent for agent in self.agents if agent not in actions]
        extra = [agent for agent in actions if agent not in self.observation_spaces]
        if missing or extra:
            raise ValueError(
                f"actions must hold one action for every live agent: missing {missing}, "
                f"unknown {extra}"
            )
        try:
            return np.array([actions[agent] for agent in self.agents])
        except (TypeError, ValueError) as err:  # ragged or non-numeric values
            raise ValueError(
                f"each action must be one integer in 0..{self.num_actions - 1}, got {actions!r}"
            ) from err

    # ------------------------------------------------------------------ PettingZoo API
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, dict], dict[str, dict]]:
        """Start a new job; ``seed`` seeds it as ``RMFSEnv(seed=)`` does (``options`` unused)."""
        if seed is None and self._first_seed is not None:
            seed = self._first_seed
        self._first_seed = None  # a later reset without a seed continues the stream
        planes, info = self.warehouse.reset(seed=None if seed is None else int(seed))
        self._started = True
        self.agents = self.possible_agents[:]
        return self._split(planes, info)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Move every AGV at once (``actions``: one per live agent)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError(
                "the episode is over (every agent terminated or truncated): call reset()"
            )
        planes, _, terminated, truncated, info = self.warehouse.step(self._actions(actions))
        observations, infos = self._split(planes, info)
        agents = self.possible_agents
        rewards = dict(zip(agents, info["agent_rewards"].tolist()))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """An RGB frame (``uint8`` ``[H*px, W*px, 3]``) with ``render_mode="rgb_array"``."""
        return self.warehouse.render()

    def close(self) -> None:
        self.warehouse.close()


def parallel_env(**kwargs: Any) -> RMFSParallelEnv:
    """PettingZoo's constructor convention: ``parallel_env(**kwargs)`` is ``RMFSParallelEnv``.

    Examples:
        >>> from sdqn_torchrl.envs import pettingzoo as rmfs
        >>> rmfs.parallel_env(num_agvs=2).possible_agents
        ['agv_0', 'agv_1']
    """
    return RMFSParallelEnv(**kwargs)
