"""The RMFS warehouse simulator as a natively batched, multi-agent TorchRL environment."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from sdqn_torchrl._moves import STAY, action_deltas, resolve_conflicts_flat
from sdqn_torchrl._phases import PHASE_IDLE
from sdqn_torchrl.envs._rmfs_moves import MovementRules
from sdqn_torchrl.envs._rmfs_specs import rmfs_specs
from sdqn_torchrl.envs._rmfs_tasks import TaskAssignment
from sdqn_torchrl.envs.layout import POD, LayoutError, WarehouseLayout

__all__ = ["RMFSEnv"]

# The simulation state: plain tensors, replaced (never modified in place) by every step.
_STATE = frozenset(
    (
        "_pos",
        "_last_pos",
        "_target",
        "_loaded",
        "_phase",
        "_task",
        "_collision",
        "_goal",
        "_pod_map",
        "_order",
        "_next_task",
        "_returned",
        "_steps",
        "_cell",
        "_target_cell",
        "_move_ok",
        "_mask",
    )
)
#: Static tables built once at construction; moved by ``env.to(device)`` like the state.
_TABLES = (
    "grid",
    "pod_cells",
    "station_cells",
    "start_cells",
    "_deltas",
    "_pod_index",
    "_nearest_station",
    "_passable",
    "_pad_weights",
    "_offsets",
    "_strand_component",
    "_strand_reach",
)


class RMFSEnv(MovementRules, TaskAssignment, EnvBase):
    """A robotic mobile fulfillment system: AGVs fetch pods, bring them to stations, return them.

    ``batch_size=[N]`` simulates ``N`` independent warehouses in one tensor program; every step is
    vectorised over environments and agents. The env owns physics and tasks only and exposes
    compact state (coordinates, flags, maps); collision-ending rules, reward shaping and the
    network's observation planes are transforms (:mod:`sdqn_torchrl.transforms`).

    **The job.** Every pod is served once, in a random order drawn at reset. A task has three legs:
    unloaded to the pod's spot (the AGV lifts it: the pod leaves its spot), loaded to a picking
    station (``station_assignment``: a uniformly random station, or the nearest one), loaded back
    to the pod's spot (the pod is put down and counts in ``"pods_returned"``). The AGV then takes
    the next pod of the job; when none is left it is idle (phase 3, target = its own cell) and may
    stay where it is. The job is done when every pod has been returned.

    **Movement.** Actions ``0 up, 1 right, 2 down, 3 left, 4 stay`` (``num_actions=4`` drops
    "stay" from the action spec, as in the paper's single-AGV setting; the env still executes 4 as
    "stay", which only a safety filter emits). Unloaded AGVs may drive under pod spots; a loaded
    AGV may enter a pod spot only if it is its target; a picking station only if it is the target;
    walls and the grid edge never. AGVs move simultaneously; two AGVs entering one cell, two AGVs
    swapping cells, and entering a cell whose occupant stays (or is blocked) are collisions, while
    following an AGV into the cell it vacates is allowed (see
    :func:`sdqn_torchrl._moves.resolve_conflicts`, a fixpoint that never puts two AGVs in a cell).
    A blocked move leaves the AGV where it was (the paper's "revert to the previous position") and
    sets ``("agents", "collision")``.

    **Rewards.** ``("agents", "reward")`` is ``goal_reward`` (+1) when the AGV reaches its current
    target and ``collision_reward`` (-1) when its move was blocked, 0 otherwise. The paper's
    distance shaping is the :class:`~sdqn_torchrl.transforms.DistanceShaping` transform.

    **Episodes.** The env never ends an episode on a collision (that is the
    :class:`~sdqn_torchrl.transforms.CollisionAllowance` transform's decision). The root
    ``"done"`` is set when the job is finished (``"terminated"``) or after ``max_steps`` steps
    (``"truncated"``). Reaching a leg's target sets ``("agents", "terminated")`` and
    ``("agents", "done")`` for that agent on that step only: the transition is terminal for the
    agent's Q-learning target (no bootstrap through the goal, as in the paper's Algorithm 1) while
    the warehouse goes on with the next leg. TorchRL's collectors and ``rollout`` reset only on the
    root ``"done"``; losses given ``done=("agents", "done")`` and
    ``terminated=("agents", "terminated")`` stop bootstrapping at leg ends. When the root is done
    all agent flags are set too.

    **Keys** (``*B`` = batch size, ``A`` = AGVs): ``("agents", "position")``, ``"last_position"``
    (position one step earlier), ``"target"`` int64 ``[*B, A, 2]`` (row, col);
    ``("agents", "loaded")``, ``"collision"``, ``"goal_reached"`` bool ``[*B, A, 1]``;
    ``("agents", "phase")`` int64 ``[*B, A, 1]`` (0 to pod, 1 to station, 2 return, 3 idle);
    ``("agents", "action_mask")`` bool ``[*B, A, 5]`` (moves that hit no wall, edge, forbidden
    cell or currently occupied cell, and, with ``mask_stranding``, no move that strands a loaded
    AGV; "stay" always allowed); ``"pod_map"`` bool ``[*B, H, W]``
    (pods standing on their spots); ``"pods_returned"``, ``"job_steps"`` int64 ``[*B, 1]``.
    **Stranding (our extension of the paper's rules).** From a picking station a loaded AGV can
    step into a pocket closed by stations it may not enter (``paper``: ``(15, 4)``, ``(15, 10)``,
    ...); its target is then unreachable for good and no policy can finish the job. With
    ``mask_stranding=True`` (default) such moves are masked in ``("agents", "action_mask")``: a
    loaded AGV's move is masked when its target cannot be reached from the entered cell under the
    loaded movement rules (table: :meth:`WarehouseLayout.loaded_reach`). The physics is the
    paper's: a chosen masked move is still executed; a
    :class:`~sdqn_torchrl.transforms.SafetyFilter` turns masked moves into its fallback.

    The returned tensors are the env's state itself (no copies; the env never modifies them in
    place after returning them): modify them out of place only.

    Args:
        layout: a :class:`WarehouseLayout`, a shipped layout name (``"paper"``) or a map file.
        num_agvs: number of AGVs (at most the layout's start cells; AGV ``i`` starts on the
            ``i``-th ``@``).
        batch_size: ``()`` or ``[N]``.
        device: torch device of every tensor.
        max_steps: steps after which the episode is truncated.
        num_actions: 5 (with "stay") or 4 (without).
        goal_reward: reward for reaching the current target (the paper's ``R_goal``).
        collision_reward: reward for a blocked move (the paper's ``R_fail``).
        station_assignment: ``"random"`` (default: the task's station is drawn uniformly) or
            ``"nearest"`` (the station closest to the pod by loaded path length).
        mask_stranding: mask the moves after which a loaded AGV's target is unreachable (see
            "Stranding" above); ``False``: the mask has only the paper's static rules.
        seed: seed of the env's own ``torch.Generator`` (job orders, stations). ``None`` draws it
            from torch's global RNG, so ``torch.manual_seed`` makes runs reproducible.

    Examples:
        >>> env = RMFSEnv("paper", num_agvs=2, batch_size=[4], seed=0)
        >>> td = env.rollout(3, break_when_any_done=False)
        >>> td["next", "agents", "position"].shape
        torch.Size([4, 3, 2, 2])
        >>> int(env.layout.num_pods)
        100
    """

    metadata = {"render_modes": ["rgb_array"]}
    batch_locked = True

    def __init__(
        self,
        layout: str | Path | WarehouseLayout = "paper",
        num_agvs: int = 1,
        batch_size: torch.Size | tuple | list | int = (),
        device: torch.device | str = "cpu",
        max_steps: int = 18_000,
        num_actions: int = 5,
        goal_reward: float = 1.0,
        collision_reward: float = -1.0,
        station_assignment: str = "random",
        seed: int | None = None,
        mask_stranding: bool = True,
    ) -> None:
        if isinstance(batch_size, int):
            batch_size = [batch_size]
        batch_size = torch.Size(batch_size)
        if len(batch_size) > 1:
            raise ValueError(f"RMFSEnv supports batch_size () or [N], got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.layout = WarehouseLayout.load(layout)
        if not isinstance(num_agvs, int) or num_agvs < 1:
            raise LayoutError(f"num_agvs must be a positive integer, got {num_agvs!r}")
        if station_assignment not in ("random", "nearest"):
            raise ValueError(
                f"station_assignment must be 'random' or 'nearest', got {station_assignment!r}"
            )
        # random assignment: every pod needs a loaded round trip to every station
        self.layout.validate(num_agvs=num_agvs, station_assignment=station_assignment)
        if num_actions not in (4, 5):
            raise ValueError(f"num_actions must be 4 (no 'stay') or 5, got {num_actions}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.num_agvs = num_agvs
        self.num_actions = num_actions
        self.max_steps = int(max_steps)
        self.goal_reward = float(goal_reward)
        self.collision_reward = float(collision_reward)
        self.station_assignment = station_assignment
        self.mask_stranding = bool(mask_stranding)
        self._num_envs = int(batch_size.numel())  # 1 for an unbatched env
        self._agents_batch = torch.Size((*batch_size, num_agvs))

        dev = self.device
        height, width = self.layout.shape
        self.grid = self.layout.grid.to(dev)
        self.pod_cells = self.layout.pod_cells.to(dev)  # [P, 2]
        self.station_cells = self.layout.station_cells.to(dev)  # [S, 2]
        self.start_cells = torch.tensor(self.layout.start_cells[:num_agvs], device=dev).view(-1, 2)
        self._deltas = action_deltas(dev)
        self._pod_index = torch.full((height, width), -1, dtype=torch.int64, device=dev)
        self._pod_index[self.pod_cells[:, 0], self.pod_cells[:, 1]] = torch.arange(
            self.layout.num_pods, device=dev
        )
        if station_assignment == "nearest":
            dist = self.layout.distance_fields(loaded=True)
            st_idx = self.layout.station_cells[:, 0] * width + self.layout.station_cells[:, 1]
            pods = self.layout.pod_cells
            self._nearest_station = dist[st_idx][:, pods[:, 0], pods[:, 1]].argmin(0).to(dev)
        self._make_lookup_tables()
        self._generator = torch.Generator(device=dev)
        (
            self.full_observation_spec_unbatched,
            self.full_action_spec_unbatched,
            self.full_reward_spec_unbatched,
            self.full_done_spec_unbatched,
        ) = rmfs_specs(self.layout.shape, num_agvs, self.layout.num_pods, num_actions, dev)
        self._init_state()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    def __setattr__(self, key: str, value) -> None:
        # State tensors go straight into __dict__: nn.Module.__setattr__'s parameter/buffer
        # bookkeeping costs ~10 us per assignment, about a tenth of a step at batch size 1.
        if key in _STATE:
            self.__dict__[key] = value
        else:
            super().__setattr__(key, value)

    def _apply(self, fn, recurse: bool = True):
        """Apply ``fn`` to the state and the static tables too (``env.to(device)`` calls this).

        They are plain tensor attributes, not buffers (see ``__setattr__``), so ``nn.Module``
        would leave them behind; ``EnvBase.to`` moves the specs and sets ``env.device``. The
        random generator is device-bound: a new one on the new device continues the episode
        order deterministically (seeded by a draw from the old one).
        """
        out = super()._apply(fn, recurse)
        for name in (*_STATE, *_TABLES):
            value = self.__dict__.get(name)
            if isinstance(value, torch.Tensor):
                self.__dict__[name] = fn(value)
        device = self._pos.device
        if self._generator.device != device:
            seed = int(torch.randint(0, 2**62, (), generator=self._generator))
            self._generator = torch.Generator(device=device).manual_seed(seed)
        return out

    # ------------------------------------------------------------------ state
    def _init_state(self) -> None:
        n, a, dev = self._num_envs, self.num_agvs, self.device
        height, width = self.layout.shape
        pods = self.layout.num_pods
        self._pos = torch.zeros(n, a, 2, dtype=torch.int64, device=dev)
        self._last_pos = torch.zeros_like(self._pos)
        self._target = torch.zeros_like(self._pos)
        self._loaded = torch.zeros(n, a, dtype=torch.bool, device=dev)
        self._phase = torch.zeros(n, a, dtype=torch.int64, device=dev)
        self._task = torch.zeros(n, a, dtype=torch.int64, device=dev)  # pod index
        self._collision = torch.zeros(n, a, dtype=torch.bool, device=dev)
        self._goal = torch.zeros(n, a, dtype=torch.bool, device=dev)
        self._pod_map = torch.zeros(n, height, width, dtype=torch.bool, device=dev)
        self._order = torch.zeros(n, pods, dtype=torch.int64, device=dev)
        self._next_task = torch.zeros(n, dtype=torch.int64, device=dev)
        self._returned = torch.zeros(n, dtype=torch.int64, device=dev)
        self._steps = torch.zeros(n, dtype=torch.int64, device=dev)
        # derived: padded flat cells of positions and targets (updated with them), and, from the
        # last observation, the action mask and which of the 5 moves the static rules allow
        # (the next step reuses it)
        self._cell = self._padded_cell(self._pos)
        self._target_cell = self._padded_cell(self._target)
        self._move_ok = torch.zeros(n, a, 5, dtype=torch.bool, device=dev)
        self._mask = torch.zeros(n, a, 5, dtype=torch.bool, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._generator.manual_seed(int(seed) % (2**63))

    def _observation(
        self, rows: torch.Tensor | None = None, agents: dict | None = None, root: dict | None = None
    ) -> TensorDict:
        """The output tensordict: the observation plus ``agents`` / ``root`` extra entries.

        Entries are ``[n, ...]`` internally; an unbatched env drops that dim (views, no
        tensordict indexing). No copies: every state update is out of place (new tensors each
        step), so a returned tensor is never modified by a later step. Consumers must not
        modify the returned tensors in place either (torchrl's envs, transforms and collectors
        do not). ``rows``: only these envs changed since the last observation (partial reset).
        """
        agents = {
            "position": self._pos,
            "last_position": self._last_pos,
            "target": self._target,
            "loaded": self._loaded.unsqueeze(-1),
            "phase": self._phase.unsqueeze(-1),
            "action_mask": self._action_mask(rows),
            "collision": self._collision.unsqueeze(-1),
            "goal_reached": self._goal.unsqueeze(-1),
            **(agents or {}),
        }
        root = {
            "pod_map": self._pod_map,
            "pods_returned": self._returned.unsqueeze(-1),
            "job_steps": self._steps.unsqueeze(-1),
            **(root or {}),
        }
        lead = self.batch_size
        if not lead:
            agents = {key: value[0] for key, value in agents.items()}
            root = {key: value[0] for key, value in root.items()}
        # _new_unsafe: the entries are built here with the right shapes and device, so the
        # per-entry validation of TensorDict() (a tenth of a step at batch size 1) is skipped
        root["agents"] = TensorDict._new_unsafe(
            agents, batch_size=self._agents_batch, device=self.device
        )
        return TensorDict._new_unsafe(root, batch_size=lead, device=self.device)

    # ------------------------------------------------------------------ reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, a, dev = self._num_envs, self.num_agvs, self.device
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n, -1).any(-1)
        # drawn for every env (even those not reset) so the generator advances as it always did
        rand = torch.rand(n, self.layout.num_pods, generator=self._generator, device=dev)
        rows = None
        if mask is None or bool(mask.all()):
            self._reset_all(rand)
        else:
            # partial reset: touch only the rows being reset (index ops, no full-batch where)
            rows = mask.nonzero().squeeze(-1)
            k = rows.numel()
            starts = self.start_cells.unsqueeze(0).expand(k, -1, -1)
            self._pos = self._pos.index_copy(0, rows, starts)
            self._last_pos = self._last_pos.index_copy(0, rows, starts)
            self._loaded = self._loaded.index_fill(0, rows, False)
            self._collision = self._collision.index_fill(0, rows, False)
            self._goal = self._goal.index_fill(0, rows, False)
            full_map = (self.grid == POD).unsqueeze(0).expand(k, -1, -1)
            self._pod_map = self._pod_map.index_copy(0, rows, full_map)
            self._order = self._order.index_copy(0, rows, rand.index_select(0, rows).argsort(-1))
            self._next_task = self._next_task.index_fill(0, rows, 0)
            self._returned = self._returned.index_fill(0, rows, 0)
            self._steps = self._steps.index_fill(0, rows, 0)
            self._assign_rows(rows)
        self._cell = self._padded_cell(self._pos)

        def zeros(*shape):
            return torch.zeros(n, *shape, dtype=torch.bool, device=dev)

        return self._observation(
            rows,
            agents={"done": zeros(a, 1), "terminated": zeros(a, 1)},
            root={"done": zeros(1), "terminated": zeros(1), "truncated": zeros(1)},
        )

    def _reset_all(self, rand: torch.Tensor) -> None:
        n, a = self._num_envs, self.num_agvs
        height, width = self.layout.shape
        self._pos = self.start_cells.unsqueeze(0).expand(n, -1, -1).clone()
        self._last_pos = self._pos.clone()
        self._loaded = torch.zeros(n, a, dtype=torch.bool, device=self.device)
        self._collision = torch.zeros_like(self._loaded)
        self._goal = torch.zeros_like(self._loaded)
        self._pod_map = (self.grid == POD).unsqueeze(0).expand(n, -1, -1).clone()
        self._order = rand.argsort(-1)
        self._next_task = torch.zeros_like(self._next_task)
        self._returned = torch.zeros_like(self._returned)
        self._steps = torch.zeros_like(self._steps)
        self._assign_tasks(torch.ones(n, a, dtype=torch.bool, device=self.device))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n, a, dev = self._num_envs, self.num_agvs, self.device
        action = tensordict.get(("agents", "action")).reshape(n, a).to(dev).long()
        # the static rules for all 5 moves were evaluated with the last observation; the gather
        # is also the action range check, without a host sync per step (see _gather_move_ok)
        valid = self._gather_move_ok(action)
        attempting = action != STAY
        offset = self._offsets.take(action)
        desired = self._cell + offset
        moving = resolve_conflicts_flat(self._cell, desired, attempting & valid)
        self._collision = attempting ^ moving  # movers are a subset of the attempting agents
        self._last_pos = self._pos
        self._pos = self._pos + self._deltas.index_select(0, action.flatten()).view(
            n, a, 2
        ) * moving.unsqueeze(-1)
        self._cell = self._cell + offset * moving
        self._goal = (self._cell == self._target_cell) & moving & (self._phase != PHASE_IDLE)
        self._steps = self._steps + 1
        # goal and collision are exclusive (a goal needs a move, a collision a blocked one)
        reward = torch.where(self._goal, self.goal_reward, self._collision * self.collision_reward)
        self._advance_tasks(self._goal)
        terminated = (self._returned >= self.layout.num_pods).unsqueeze(-1)
        truncated = (self._steps >= self.max_steps).unsqueeze(-1) & ~terminated
        done = terminated | truncated
        goal = self._goal.unsqueeze(-1)
        return self._observation(
            agents={
                "reward": reward.unsqueeze(-1),
                "done": goal | done.unsqueeze(-1),
                "terminated": goal | terminated.unsqueeze(-1),
            },
            root={"done": done, "terminated": terminated, "truncated": truncated},
        )

    # ------------------------------------------------------------------ rendering
    def render(self, env_index: int = 0, cell_pixels: int = 16):
        """An RGB frame (``uint8`` numpy ``[H*px, W*px, 3]``) of one warehouse of the batch."""
        from sdqn_torchrl.envs.render import render_frame

        return render_frame(
            self.layout,
            position=self._pos[env_index],
            target=self._target[env_index],
            loaded=self._loaded[env_index],
            pod_map=self._pod_map[env_index],
            cell_pixels=cell_pixels,
        )
