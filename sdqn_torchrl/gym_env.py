"""The RMFS warehouse as a plain `gymnasium <https://gymnasium.farama.org>`_ environment.

``import sdqn_torchrl`` registers the id ``"sdqn_torchrl/RMFS-v0"`` (gymnasium 1.x has no
plugin entry points, so registration happens on import; ``gymnasium.make(
"sdqn_torchrl:sdqn_torchrl/RMFS-v0")`` imports the package itself). The env runs the same
simulator as :class:`~sdqn_torchrl.envs.RMFSEnv` (one warehouse, unbatched) and renders the
same observation planes as :class:`~sdqn_torchrl.transforms.BinaryMapEncoder`; it lives above
``envs`` and ``transforms`` because it uses both (``envs`` imports no other part of the package).

TorchRL users do not need it (``RMFSEnv`` is a native, batched TorchRL env); it is the door for
gymnasium users and libraries (and torchrl's ``GymEnv("sdqn_torchrl/RMFS-v0")`` runs it too).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from torchrl.envs.utils import step_mdp

from sdqn_torchrl._phases import PHASE_IDLE
from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.envs.layout import LayoutError
from sdqn_torchrl.transforms import BinaryMapEncoder

__all__ = ["ENV_ID", "RMFSGymEnv", "register"]

#: The gymnasium id of :class:`RMFSGymEnv`.
ENV_ID = "sdqn_torchrl/RMFS-v0"

_PAPER_CHANNELS = ("position", "last_position", "target", "loaded", "others")


class RMFSGymEnv(gymnasium.Env):
    """One RMFS warehouse behind the gymnasium API (``reset(seed=)``, ``step``, ``render``).

    **Observation** (``observation="planes"``, default): the binary planes of the paper as a
    ``Box(0, 1, uint8)`` of shape ``(A, C, H, W)`` for ``A > 1`` AGVs and ``(C, H, W)`` for one
    (channels: ``channels``, plus the pod map with ``pod_map=True``). ``observation="dict"``
    gives a ``Dict`` with those ``"planes"`` and the compact state: ``"position"``,
    ``"target"`` (``(A, 2)`` row/col), ``"loaded"`` (``(A,)``), ``"action_mask"``
    (``(A, 5)``: moves that are free now) and ``"pod_map"`` (``(H, W)``); the agent dimension is
    dropped for one AGV, as in the planes.

    **Action**: ``Discrete(num_actions)`` for one AGV, ``MultiDiscrete([num_actions] * A)`` for
    several (``0 up, 1 right, 2 down, 3 left, 4 stay``); all AGVs move at once.

    **Reward**: the sum of the AGVs' rewards of :class:`~sdqn_torchrl.envs.RMFSEnv` (``+1`` at a
    leg target, ``-1`` for a blocked move); each AGV's own reward is in ``info["agent_rewards"]``.
    ``terminated``: every pod of the job has been returned; ``truncated``: ``max_steps`` steps.

    **Info** (every step): the job metrics so far, as :func:`~sdqn_torchrl.evaluation.
    evaluate_policy` counts them: ``completion_degree`` (pods returned / pods), ``pods_returned``,
    ``job_steps``, ``action_length`` (actions of AGVs that had a task, waits included: the
    paper's action length once the job is done), ``collisions`` (blocked moves),
    ``legs_completed``, ``finished``; and the step's ``agent_rewards``, ``goal_reached``,
    ``collision`` (per AGV) and ``action_mask`` (``(A, 5)``, for masked policies).

    **Seeding**: ``reset(seed=s)`` seeds the simulator's generator exactly as
    ``RMFSEnv(..., seed=s)`` does, so both give the same job and the same transitions for the
    same actions; ``reset()`` without a seed continues the stream (the first one draws the seed
    from gymnasium's ``np_random``).

    Args:
        layout: a shipped layout name (``"paper"``, ``"large"``), a map file or a
            :class:`~sdqn_torchrl.envs.WarehouseLayout`.
        num_agvs: number of AGVs.
        max_steps: steps after which the episode is truncated.
        num_actions: 5 (with "stay") or 4.
        goal_reward / collision_reward / station_assignment / mask_stranding: as in ``RMFSEnv``.
        channels: observation planes (names of :data:`sdqn_torchrl.transforms.encoding.CHANNELS`).
        pod_map: add the pod-map plane.
        observation: ``"planes"`` (a ``Box``) or ``"dict"``.
        render_mode: ``None`` or ``"rgb_array"``.
        cell_pixels: pixels per cell of ``render()`` (32: a 512 px frame of the paper layout).
        device: torch device of the simulator.

    Examples:
        >>> import gymnasium
        >>> import sdqn_torchrl  # registers "sdqn_torchrl/RMFS-v0"
        >>> env = gymnasium.make("sdqn_torchrl/RMFS-v0", layout="paper", num_agvs=8)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space
        ((8, 5, 16, 16), MultiDiscrete([5 5 5 5 5 5 5 5]))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> info["job_steps"], info["completion_degree"]
        (1, 0.0)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        layout: str | WarehouseLayout = "paper",
        num_agvs: int = 1,
        max_steps: int = 18_000,
        num_actions: int = 5,
        goal_reward: float = 1.0,
        collision_reward: float = -1.0,
        station_assignment: str = "random",
        mask_stranding: bool = True,
        channels: Sequence[str] = _PAPER_CHANNELS,
        pod_map: bool = False,
        observation: str = "planes",
        render_mode: str | None = None,
        cell_pixels: int = 32,
        device: torch.device | str = "cpu",
    ) -> None:
        if observation not in ("planes", "dict"):
            raise ValueError(f"observation must be 'planes' or 'dict', got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got "
                f"{render_mode!r}"
            )
        if not isinstance(num_agvs, (int, np.integer)) or isinstance(num_agvs, bool):
            raise LayoutError(f"num_agvs must be a positive integer, got {num_agvs!r}")
        # seed=0 only fixes the generator until the first reset (which always seeds it)
        self.sim = RMFSEnv(
            layout,
            num_agvs=int(num_agvs),
            device=device,
            max_steps=max_steps,
            num_actions=num_actions,
            goal_reward=goal_reward,
            collision_reward=collision_reward,
            station_assignment=station_assignment,
            mask_stranding=mask_stranding,
            seed=0,
        )
        self.layout = self.sim.layout
        self.num_agvs = int(num_agvs)
        self.encoder = BinaryMapEncoder(
            self.layout.shape, channels=channels, pod_map=pod_map, dtype=torch.bool
        )
        self.observation_mode = observation
        self.render_mode = render_mode
        self.cell_pixels = int(cell_pixels)
        self._single = self.num_agvs == 1
        height, width = self.layout.shape
        lead = () if self._single else (self.num_agvs,)
        planes = spaces.Box(
            0, 1, shape=(*lead, self.encoder.num_channels, height, width), dtype=np.uint8
        )
        if observation == "planes":
            self.observation_space = planes
        else:
            high = np.broadcast_to(np.array([height - 1, width - 1]), (*lead, 2))
            self.observation_space = spaces.Dict(
                {
                    "planes": planes,
                    "position": spaces.Box(0, high, shape=(*lead, 2), dtype=np.int64),
                    "target": spaces.Box(0, high, shape=(*lead, 2), dtype=np.int64),
                    "loaded": spaces.MultiBinary(lead if lead else 1),
                    "action_mask": spaces.MultiBinary((*lead, 5)),
                    "pod_map": spaces.MultiBinary((height, width)),
                }
            )
        if self._single:
            self.action_space = spaces.Discrete(num_actions)
        else:
            self.action_space = spaces.MultiDiscrete(np.full(self.num_agvs, num_actions))
        self._td = None
        self._seeded = False

    # ------------------------------------------------------------------ helpers
    def _agent(self, value: torch.Tensor) -> np.ndarray:
        """A per-agent tensor ``[A, ...]`` as numpy, without the agent dim for one AGV."""
        # a copy: the simulator returns its own state tensors, which live on across steps
        array = value.detach().cpu().numpy()
        return (array[0] if self._single else array).copy()

    def _observation(self, td) -> np.ndarray | dict[str, np.ndarray]:
        planes = self._agent(self.encoder.render(td).view(torch.uint8))
        if self.observation_mode == "planes":
            return planes
        loaded = td.get(("agents", "loaded")).reshape(-1).to(torch.int8)
        return {
            "planes": planes,
            "position": self._agent(td.get(("agents", "position"))),
            "target": self._agent(td.get(("agents", "target"))),
            "loaded": loaded.cpu().numpy().copy(),
            "action_mask": self._agent(td.get(("agents", "action_mask")).to(torch.int8)),
            "pod_map": td.get("pod_map").to(torch.int8).cpu().numpy().copy(),
        }

    def _info(self, td, reward: torch.Tensor | None = None) -> dict[str, Any]:
        returned = int(td.get("pods_returned").item())
        goal = td.get(("agents", "goal_reached")).reshape(-1)
        collision = td.get(("agents", "collision")).reshape(-1)
        if reward is None:
            reward = torch.zeros(self.num_agvs)
        return {
            "completion_degree": returned / self.layout.num_pods,
            "pods_returned": returned,
            "job_steps": int(td.get("job_steps").item()),
            "action_length": self._action_length,
            "collisions": self._collisions,
            "legs_completed": self._legs,
            "finished": returned >= self.layout.num_pods,
            "agent_rewards": reward.reshape(-1).cpu().numpy().astype(np.float32),
            "goal_reached": goal.cpu().numpy().copy(),
            "collision": collision.cpu().numpy().copy(),
            "action_mask": td.get(("agents", "action_mask")).cpu().numpy().copy(),
        }

    def _action_tensor(self, action) -> torch.Tensor:
        array = np.asarray(action)
        if array.size != self.num_agvs or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(
                f"action must be {self.num_agvs} integer(s) in 0..{self.action_space_n - 1} "
                f"(one per AGV), got {action!r}"
            )
        return torch.as_tensor(array.reshape(self.num_agvs), dtype=torch.int64)

    @property
    def action_space_n(self) -> int:
        """Actions per AGV."""
        return self.sim.num_actions

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.sim.set_seed(int(seed))
            self._seeded = True
        elif not self._seeded:
            self.sim.set_seed(int(self.np_random.integers(2**62)))
            self._seeded = True
        self._td = self.sim.reset()
        self._action_length = 0
        self._collisions = 0
        self._legs = 0
        return self._observation(self._td), self._info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        action = self._action_tensor(action)
        if int(action.min()) < 0 or int(action.max()) >= self.sim.num_actions:
            raise ValueError(
                f"action values must be in 0..{self.sim.num_actions - 1}, got {action.tolist()}"
            )
        busy = int((self._td.get(("agents", "phase")).reshape(-1) != PHASE_IDLE).sum())
        td = self._td.clone(False)
        td.set(("agents", "action"), action.to(self.sim.device))
        td = self.sim.step(td)
        nxt = td.get("next")
        reward = nxt.get(("agents", "reward"))
        self._action_length += busy
        self._collisions += int(nxt.get(("agents", "collision")).sum())
        self._legs += int(nxt.get(("agents", "goal_reached")).sum())
        self._td = step_mdp(td, exclude_action=True)
        terminated = bool(nxt.get("terminated").item())
        truncated = bool(nxt.get("truncated").item())
        return (
            self._observation(nxt),
            float(reward.sum()),
            terminated,
            truncated,
            self._info(nxt, reward),
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn('render() needs render_mode="rgb_array" at construction')
            return None
        if self._td is None:
            raise RuntimeError("call reset() before render()")
        return self.sim.render(cell_pixels=self.cell_pixels)


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent; ``import sdqn_torchrl`` calls it)."""
    from gymnasium.envs.registration import registry

    if ENV_ID not in registry:
        gymnasium.register(id=ENV_ID, entry_point="sdqn_torchrl.gym_env:RMFSGymEnv")
