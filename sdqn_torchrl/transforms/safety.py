"""The paper's deployment "action detection" (colliding moves become "stay"), and the PIBT shield."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Binary, Categorical, Composite
from torchrl.envs.transforms import Transform

from sdqn_torchrl import _moves, _pibt
from sdqn_torchrl._moves import STAY, resolve_conflicts
from sdqn_torchrl._phases import PHASE_IDLE
from sdqn_torchrl.transforms._counter import count_spec, reset_count, with_state_entry

__all__ = ["SafetyFilter"]


class SafetyFilter(Transform):
    """Inverse (action) transform that turns every move that would collide into "stay".

    Before the env executes a step, each agent's chosen action is checked against

    * the env's static action mask at time ``t`` (``action_mask_key``, bool ``[*B, A, K]``: walls,
      grid edges, forbidden cells, cells occupied right now), if given;
    * the grid bounds (``grid_shape``), if given (useful for envs without an action mask);
    * the other agents' choices in the same step, with the env's own rule
      :func:`sdqn_torchrl._moves.resolve_conflicts` (two agents into one cell, swaps, entering a
      cell whose occupant stays or is itself stopped).

    Every action that fails a check is replaced by ``stay_action`` (a fixpoint: stopping one
    agent can stop the agent behind it). Since the env resolves moves with the same function,
    the filtered joint action collides nowhere. The mask is conservative (it forbids following
    an agent into the cell it vacates), so the filter is too.

    What the user sees (torchrl 0.15): ``TransformedEnv._step`` hands a shallow copy of the input
    to the inverse transforms, so the base env executes the filtered action while the rollout
    keeps the *policy's* action under ``action_key``. The filter reports what it did in
    ``"next"``: ``override_key`` (bool ``[*B, A, 1]``, this step's overridden agents),
    ``count_key`` (int64 ``[*B, 1]``, overrides since the env's reset, also a state entry so it
    is reset per environment on partial resets) and, if ``executed_action_key`` is set, the
    action actually executed.

    Works with a 4-action policy (no "stay" output): the env must accept ``stay_action`` anyway.

    Args:
        action_key: the agents' action entry (int64 ``[*B, A]``).
        position_key: int64 ``[*B, A, 2]`` ``(row, col)`` at time ``t``.
        action_mask_key: bool ``[*B, A, K]`` static mask at time ``t``, or ``None``.
        stay_action: the index that means "stay".
        action_deltas: ``[K, 2]`` (row, col) delta per action; defaults to the shared
            :data:`~sdqn_torchrl._moves.ACTION_DELTAS` (0 up, 1 right, 2 down, 3 left, 4 stay).
        grid_shape: ``(H, W)``: also stop moves that leave the grid, or ``None``.
        count_key: cumulative override count per environment.
        override_key: per-agent flags of this step.
        executed_action_key: if not ``None``, the executed action is written there in ``"next"``.
        fallback: what replaces a colliding move. ``"stay"`` (the paper's "changed to stop").
            ``"best_safe"``: the agent's best-valued action (``action_value_key``, written by
            a ``QValueActor``) that is safe given the others' moves, stay if none is. Why: after
            a stop a deterministic policy sees (almost) the same state and picks the same
            colliding move again, so one conversion error can freeze a single AGV for good.
            ``"pibt"``: the CS-PIBT shield (Veerapaneni et al., ICAPS 2024): the joint action
            is planned by the PIBT core (:mod:`sdqn_torchrl._pibt`, with the RMFS rules: no
            stranding, dead-end zones) with each agent's candidate moves, stay included,
            ordered by the policy's action values (``action_value_key``; without them: the
            chosen action first, then distance-to-go). Conflicts are resolved by pushing
            instead of stopping, so the network keeps control and PIBT only changes what it
            must. ``override_key``/``count_key`` then count executed action != the network's
            best legal action (busy agents only). Needs the layout (``layout=``, or taken from
            the env this transform is appended to) and the env's target/loaded/phase/goal/
            job-steps entries (``pibt_keys``).
        action_value_key: per-action values ``[*B, A, K_policy]`` for ``fallback="best_safe"``
            and ``"pibt"``.
        pibt_age_fallback: with ``fallback="pibt"``: an agent more than this many steps past its
            last goal uses the distance order and gets top priority (PIBT's progress guarantee;
            NOTES section 7: K=25 made every prototype network finish every job). ``None``: off.
        pibt_seed: seed of the shield's priority offsets and tie breaks.
        layout: the :class:`~sdqn_torchrl.envs.WarehouseLayout` for ``fallback="pibt"``
            (default: the parent env's ``layout``).
        pibt_keys: the env's ``target``, ``loaded``, ``phase``, ``goal_reached`` and
            ``job_steps`` keys (defaults: :class:`~sdqn_torchrl.envs.RMFSEnv`'s).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(
        ...     RMFSEnv(layout="paper", num_agvs=8, batch_size=[16], seed=0), SafetyFilter()
        ... )
        >>> td = env.rollout(50, break_when_any_done=False)
        >>> bool(td["next", "agents", "collision"].any())
        False
        >>> td["next", "safety_overrides"][:, -1].sum() > 0  # random actions: it fired
        tensor(True)
    """

    invertible = True

    def __init__(
        self,
        action_key: NestedKey = ("agents", "action"),
        position_key: NestedKey = ("agents", "position"),
        action_mask_key: NestedKey | None = ("agents", "action_mask"),
        stay_action: int = STAY,
        action_deltas: torch.Tensor | Sequence[Sequence[int]] | None = None,
        grid_shape: Sequence[int] | None = None,
        count_key: NestedKey = "safety_overrides",
        override_key: NestedKey = ("agents", "safety_override"),
        executed_action_key: NestedKey | None = None,
        fallback: str = "stay",
        action_value_key: NestedKey = ("agents", "action_value"),
        pibt_age_fallback: int | None = None,
        pibt_seed: int = 0,
        layout=None,
        pibt_keys: dict[str, NestedKey] | None = None,
    ) -> None:
        if fallback not in ("stay", "best_safe", "pibt"):
            raise ValueError(
                f"SafetyFilter: fallback must be 'stay' (the paper), 'best_safe' or 'pibt', got "
                f"{fallback!r}."
            )
        if pibt_age_fallback is not None and int(pibt_age_fallback) < 0:
            raise ValueError(
                f"SafetyFilter: pibt_age_fallback must be >= 0 or None, got {pibt_age_fallback}."
            )
        self.fallback = fallback
        self.pibt_age_fallback = None if pibt_age_fallback is None else int(pibt_age_fallback)
        self.pibt_seed = int(pibt_seed)
        self._layout = layout
        self._planner = None
        keys = {
            "target": ("agents", "target"),
            "loaded": ("agents", "loaded"),
            "phase": ("agents", "phase"),
            "goal_reached": ("agents", "goal_reached"),
            "job_steps": "job_steps",
        }
        unknown = set(pibt_keys or {}) - set(keys)
        if unknown:
            raise ValueError(
                f"SafetyFilter: unknown pibt_keys {sorted(unknown)}; allowed: {sorted(keys)}."
            )
        keys.update(pibt_keys or {})
        self.pibt_keys = {name: unravel_key(key) for name, key in keys.items()}
        self.action_value_key = unravel_key(action_value_key)
        self.action_key = unravel_key(action_key)
        self.position_key = unravel_key(position_key)
        self.action_mask_key = None if action_mask_key is None else unravel_key(action_mask_key)
        self.count_key = unravel_key(count_key)
        self.override_key = unravel_key(override_key)
        self.executed_action_key = (
            None if executed_action_key is None else unravel_key(executed_action_key)
        )
        super().__init__(
            in_keys=[],
            out_keys=[],
            in_keys_inv=[self.action_key],
            out_keys_inv=[self.action_key],
        )
        self.stay_action = int(stay_action)
        deltas = _moves.action_deltas() if action_deltas is None else torch.as_tensor(action_deltas)
        if deltas.dim() != 2 or deltas.shape[-1] != 2:
            raise ValueError(
                f"SafetyFilter: action_deltas must be [K, 2], got {tuple(deltas.shape)}."
            )
        if not 0 <= self.stay_action < deltas.shape[0] or deltas[self.stay_action].any():
            raise ValueError(
                f"SafetyFilter: stay_action={self.stay_action} must index a (0, 0) row of "
                "action_deltas."
            )
        self.register_buffer("deltas", deltas.to(torch.int64), persistent=False)
        self.grid_shape = None if grid_shape is None else (int(grid_shape[0]), int(grid_shape[1]))

    def filter(self, action: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """The per-agent bool ``[*B, A]`` of actions that must be replaced by stay."""
        position = tensordict.get(self.position_key)
        stay = action == self.stay_action
        allowed = ~stay
        if self.action_mask_key is not None:
            mask = tensordict.get(self.action_mask_key, None)
            if mask is None:
                raise KeyError(
                    f"SafetyFilter: {self.action_mask_key!r} is missing from the tensordict the "
                    "env is stepped with; pass action_mask_key=None to rely on the conflict "
                    "check (and grid_shape=) only."
                )
            allowed &= mask.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        # index_select: much cheaper than advanced indexing on CPU
        desired = position + self.deltas.index_select(0, action.flatten()).view(*action.shape, 2)
        if self.grid_shape is not None:
            height, width = self.grid_shape
            inside = (desired >= 0).all(-1) & (desired[..., 0] < height) & (desired[..., 1] < width)
            allowed &= inside
        moves = resolve_conflicts(position, desired, allowed)
        return ~stay & ~moves

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key, None)
        if action is None:
            if self.missing_tolerance:
                return tensordict
            raise KeyError(f"SafetyFilter: no {self.action_key!r} in the step input.")
        if self.fallback == "pibt":
            executed = self._inv_call_pibt(action, tensordict)
            tensordict.set(self.action_key, executed)
            return tensordict
        executed = self.safe_action(action, tensordict)
        # tensordict is the shallow copy the base env steps with (TransformedEnv._step -> inv)
        tensordict.set(self.action_key, executed)
        tensordict.set(self.override_key, (executed != action).unsqueeze(-1))
        return tensordict

    def _inv_call_pibt(self, action: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """The shield: the PIBT plan with the policy's values as preferences; sets the flags."""
        if self._planner is None:
            layout = self._layout
            if layout is None:
                parent = self.parent
                base = getattr(parent, "base_env", parent)
                layout = getattr(base, "layout", None)
            if layout is None:
                raise ValueError(
                    "SafetyFilter(fallback='pibt') needs the warehouse layout: pass layout= or "
                    "append the filter to an env that has a .layout (RMFSEnv)."
                )
            self._planner = _pibt.PIBTPlanner(layout, seed=self.pibt_seed)
        keys = self.pibt_keys
        values = tensordict.get(self.action_value_key, None)
        if values is None:
            # no values: the chosen action first, the distance order after it
            preference = torch.nn.functional.one_hot(action, 5).float()
            best = action
        else:
            preference = values
            legal = tensordict.get(self.action_mask_key, None) if self.action_mask_key else None
            scored = values.float()
            if scored.shape[-1] == 4:
                scored = torch.nn.functional.pad(scored, (0, 1), value=-torch.inf)
            if legal is not None:
                scored = torch.where(legal, scored, -torch.inf)
            best = torch.where(torch.isinf(scored).all(-1), self.stay_action, scored.argmax(-1))
        executed = self._planner(
            tensordict.get(self.position_key),
            tensordict.get(keys["target"]),
            tensordict.get(keys["loaded"]),
            tensordict.get(keys["phase"]),
            tensordict.get(keys["goal_reached"], None),
            tensordict.get(keys["job_steps"], None),
            preference=preference,
            age_fallback=self.pibt_age_fallback,
        )
        busy = tensordict.get(keys["phase"]).reshape(action.shape) != PHASE_IDLE
        tensordict.set(self.override_key, ((executed != best) & busy).unsqueeze(-1))
        return executed

    def safe_action(self, action: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """The executed joint action ``[*B, A]``: ``action`` with every colliding move replaced."""
        override = self.filter(action, tensordict)
        if self.fallback == "stay" or not bool(override.any()):
            return torch.where(override, self.stay_action, action)
        values = tensordict.get(self.action_value_key, None)
        if values is None:
            raise KeyError(
                f"SafetyFilter(fallback='best_safe') needs the policy's action values under "
                f"{self.action_value_key!r} (a QValueActor writes them); set action_value_key= "
                "or use fallback='stay'."
            )
        order = torch.sort(values, dim=-1, descending=True, stable=True).indices
        current, todo = action, override
        for rank in range(1, order.shape[-1]):
            candidate = torch.where(todo, order[..., rank], current)
            bad = self.filter(candidate, tensordict)
            # a candidate that would stop an agent whose move was fine is refused (per env)
            broke = (bad & ~todo).any(-1, keepdim=True)
            accept = todo & ~bad & ~broke
            current = torch.where(accept, candidate, current)
            todo = todo & ~accept
            if not bool(todo.any()):
                break
        executed = torch.where(todo, self.stay_action, current)
        # fixpoint: a new stop can block an agent that meant to follow into the vacated cell
        bad = self.filter(executed, tensordict)
        while bool(bad.any()):
            executed = torch.where(bad, self.stay_action, executed)
            bad = self.filter(executed, tensordict)
        return executed

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # tensordict is the inverted input: it carries this step's filtered action and flags
        override = tensordict.get(self.override_key)
        batch_size = next_tensordict.batch_size
        count = tensordict.get(self.count_key) + override.reshape(*batch_size, -1).sum(
            -1, keepdim=True
        )
        next_tensordict.set(self.override_key, override)
        next_tensordict.set(self.count_key, count)
        if self.executed_action_key is not None:
            next_tensordict.set(self.executed_action_key, tensordict.get(self.action_key))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        reset_count(tensordict, tensordict_reset, self.count_key)
        position = tensordict_reset.get(self.position_key)
        tensordict_reset.set(
            self.override_key,
            torch.zeros((*position.shape[:-1], 1), dtype=torch.bool, device=position.device),
        )
        if self.executed_action_key is not None:
            tensordict_reset.set(
                self.executed_action_key,
                torch.full(
                    position.shape[:-1], self.stay_action, dtype=torch.int64, device=position.device
                ),
            )
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        try:
            agent_shape = observation_spec[self.position_key].shape[:-1]
        except KeyError as err:
            raise KeyError(
                f"SafetyFilter: the env has no {self.position_key!r} observation; set "
                "position_key= (and action_key=, action_mask_key=) to the env's entries."
            ) from err
        device = observation_spec.device
        observation_spec[self.count_key] = count_spec(observation_spec.shape, device)
        observation_spec[self.override_key] = Binary(
            n=1, shape=(*agent_shape, 1), dtype=torch.bool, device=device
        )
        if self.executed_action_key is not None:
            observation_spec[self.executed_action_key] = Categorical(
                self.deltas.shape[0], shape=agent_shape, dtype=torch.int64, device=device
            )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return with_state_entry(
            input_spec, self.count_key, count_spec(input_spec.shape, input_spec.device)
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # outputs need no transformation: the filter acts on the way in
        return tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(action_key={self.action_key}, "
            f"action_mask_key={self.action_mask_key}, stay_action={self.stay_action}, "
            f"fallback={self.fallback!r})"
        )
