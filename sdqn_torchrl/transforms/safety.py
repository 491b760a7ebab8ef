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

#: The values of ``pibt_strict_zones`` (see :class:`SafetyFilter`).
PIBT_STRICT_ZONES = (True, False, "after_stall")

#: The values of ``pibt_preference`` (see :class:`SafetyFilter`).
PIBT_PREFERENCES = ("values", "distance_first")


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

    **The PIBT shield** (``fallback="pibt"``). The *proposal* of an agent is its first legal
    action by the preference: legal under the env's static rules (walls, grid edges, loaded AGVs
    on aisles and their own target only) and no stranding move of a loaded AGV. Occupied cells
    are *not* illegal (unlike ``action_mask_key``, which forbids following an AGV into the cell
    it vacates): the env executes such moves, and PIBT and token passing rely on them. In the
    default ``pibt_mode="minimal"``, per environment:

    * if the joint proposal is collision-free under the env's rule (the fixpoint of
      :func:`~sdqn_torchrl._moves.resolve_conflicts`) and keeps the dead-end-zone rule (a
      loaded AGV enters no zone that holds or gets another loaded AGV, and none on a move
      that does not shorten its distance-to-go), it is executed unchanged: a plan that is
      already safe is not touched;
    * otherwise the agents whose proposal still holds are kept and PIBT plans the others
      around them with their preferences (kept moves reserve their cells, and a kept move into
      the cell of a replanned agent is dropped, so the result never collides); idle agents are
      not kept (pushing them out of the way costs nothing);
    * an agent that *stalls* (``pibt_stall_fallback``: its distance-to-go has not improved for
      K steps) uses the distance order, with its preference breaking ties among moves of equal
      distance, until its next goal; if its env's proposal is not safe, PIBT plans the whole
      env with the stalled agents at top priority. This is PIBT's progress argument (the top
      agent moves along a shortest path, pushing the others), so jobs still finish; unlike a
      trigger on the steps since the last goal, a stall does not fire on a long leg that
      makes progress, so it leaves good plans alone. K trades the two: a smaller K rescues a
      weak policy sooner, a larger one leaves a planner's deliberate waits alone; the default
      (16) does not fire on PIBT's own plans on ``paper`` (``results/teacher_behind_shield.md``).

    Rule (b) is what a plan that is safe by other means may break: token passing's
    reservations put several loaded AGVs in a station zone without any risk, and stopping them
    costs it much of its lead. ``pibt_strict_zones=False`` trusts such proposals, at the price
    of the completeness argument (weak policies then fill zones and deadlock head-on).

    ``pibt_mode="replan"`` is the earlier behaviour: PIBT plans every agent every step with the
    preferences as candidate orders (with distance preferences it is PIBT itself).

    **Overrides** (``fallback="pibt"``) are changed next cells: a busy agent is overridden when
    its executed next cell is neither the cell its proposal asks for nor the cell the env would
    give it if the joint proposal were executed. A blocked move turned into "stay" is not an
    override (same cell), nor is an action that differs but ends in the same cell. Note that
    ``executed_action_key`` is written in ``"next"``: after :func:`~torchrl.envs.utils.step_mdp`
    the root entry is the *previous* step's executed action, compare it with ``("next", ...)``.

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
            ``"pibt"``: the CS-PIBT shield (Veerapaneni et al., ICAPS 2024) around the PIBT
            core (:mod:`sdqn_torchrl._pibt`, with the RMFS rules: no stranding, dead-end
            zones); each agent's candidate moves, stay included, are ordered by the policy's
            action values (``action_value_key``; without them: the chosen action first, then
            distance-to-go). See "The PIBT shield" above. Needs the layout (``layout=``, or
            taken from the env this transform is appended to) and the env's target/loaded/
            phase/goal/job-steps entries (``pibt_keys``).
        action_value_key: per-action values ``[*B, A, K_policy]`` for ``fallback="best_safe"``
            and ``"pibt"``.
        pibt_age_fallback: with ``fallback="pibt"``: an agent more than this many steps past its
            last goal uses the distance order and gets top priority. ``None`` (default): off.
            It also fires on ordinary long legs, so it overrides good plans; prefer
            ``pibt_stall_fallback`` (kept to reproduce earlier runs with ``pibt_mode="replan"``).
        pibt_mode: with ``fallback="pibt"``: ``"minimal"`` (default, minimal intervention) or
            ``"replan"`` (PIBT plans every env every step, the earlier behaviour).
        pibt_stall_fallback: with ``fallback="pibt"``: an agent whose distance-to-go has not
            improved on its best since its last goal for more than this many steps uses the
            distance order and gets top priority until its next goal. ``None``: off (then
            nothing guarantees progress in ``"minimal"`` mode: a fleet that always stays is
            safe, and is left alone).
        pibt_strict_zones: with ``pibt_mode="minimal"``: ``True`` (default): a proposal is
            executed unchanged only if it also keeps the dead-end-zone rule. ``False``: only
            PIBT's own moves keep it, a collision-free proposal that fills a zone is trusted;
            this keeps plans that are safe by other means (token passing's reservations) but
            loses the completeness argument: weak policies fill zones and deadlock.
            ``"after_stall"``: trusted until an agent of the env stalls (stall fallback), strict
            for the rest of the job; a planner that never stalls is left alone, but a zone
            filled before the first stall can still deadlock (no completeness argument).
        pibt_preference: with ``fallback="pibt"``: ``"values"`` (default): each agent's
            candidates are ordered by the policy's action values. ``"distance_first"``: by
            distance-to-go first, the values breaking ties among moves of equal distance only,
            i.e. PIBT whose random tie-breaks are replaced by the policy's choice (the policy
            cannot make an agent wait or detour; overrides still count the executed next cells
            that differ from the policy's own first choice).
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

        The PIBT shield leaves a plan that is already safe alone (PIBT's own actions here):

        >>> from sdqn_torchrl.modules.pibt import PIBTPolicy
        >>> env = TransformedEnv(
        ...     RMFSEnv(layout="paper", num_agvs=8, batch_size=[2], seed=0),
        ...     SafetyFilter(fallback="pibt"),
        ... )
        >>> td = env.rollout(100, PIBTPolicy(env.base_env.layout), break_when_any_done=False)
        >>> int(td["next", "safety_overrides"][:, -1].sum())
        0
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
        pibt_mode: str = "minimal",
        pibt_stall_fallback: int | None = 16,
        pibt_strict_zones: bool | str = True,
        pibt_preference: str = "values",
        layout=None,
        pibt_keys: dict[str, NestedKey] | None = None,
    ) -> None:
        if fallback not in ("stay", "best_safe", "pibt"):
            raise ValueError(
                f"SafetyFilter: fallback must be 'stay' (the paper), 'best_safe' or 'pibt', got "
                f"{fallback!r}."
            )
        for name, k in (
            ("pibt_age_fallback", pibt_age_fallback),
            ("pibt_stall_fallback", pibt_stall_fallback),
        ):
            if k is not None and int(k) < 0:
                raise ValueError(f"SafetyFilter: {name} must be >= 0 or None, got {k}.")
        if pibt_mode not in ("minimal", "replan"):
            raise ValueError(
                f"SafetyFilter: pibt_mode must be 'minimal' (execute a safe proposal unchanged) "
                f"or 'replan' (PIBT plans every step), got {pibt_mode!r}."
            )
        self.fallback = fallback
        self.pibt_mode = pibt_mode
        if pibt_strict_zones not in PIBT_STRICT_ZONES:
            raise ValueError(
                f"SafetyFilter: pibt_strict_zones must be True, False or 'after_stall', got "
                f"{pibt_strict_zones!r}."
            )
        self.pibt_strict_zones = pibt_strict_zones
        if pibt_preference not in PIBT_PREFERENCES:
            raise ValueError(
                f"SafetyFilter: pibt_preference must be one of {PIBT_PREFERENCES}, got "
                f"{pibt_preference!r}."
            )
        self.pibt_preference = pibt_preference
        self.pibt_age_fallback = None if pibt_age_fallback is None else int(pibt_age_fallback)
        self.pibt_stall_fallback = None if pibt_stall_fallback is None else int(pibt_stall_fallback)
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
        # the PIBT core's own encoding, whatever action_deltas says
        self._pibt_deltas = _moves.action_deltas()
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
        # no values: the chosen action first, the distance order after it
        preference = torch.nn.functional.one_hot(action, 5).float() if values is None else values
        position = tensordict.get(self.position_key)
        executed = self._planner(
            position,
            tensordict.get(keys["target"]),
            tensordict.get(keys["loaded"]),
            tensordict.get(keys["phase"]),
            tensordict.get(keys["goal_reached"], None),
            tensordict.get(keys["job_steps"], None),
            preference=preference,
            age_fallback=self.pibt_age_fallback,
            stall_fallback=self.pibt_stall_fallback,
            minimal=self.pibt_mode == "minimal",
            proposal_zones=self.pibt_strict_zones,
            distance_first=self.pibt_preference == "distance_first",
        )
        # an override is a changed next cell: the executed one is neither the cell the proposal
        # (each agent's first legal action by the preference) asks for, nor the cell the env
        # would give it if the joint proposal were executed (a blocked move stays put). An env
        # that executes its proposal unchanged has none, so only the other envs are resolved.
        agents = action.shape[-1]
        proposal = torch.from_numpy(self._planner.last_proposal).to(position.device)
        proposal = proposal.reshape(-1, agents)
        executed_flat = executed.reshape(-1, agents)
        busy = tensordict.get(keys["phase"]).reshape(-1, agents) != PHASE_IDLE
        changed = torch.zeros_like(busy)
        rows = (executed_flat != proposal).any(-1).nonzero().squeeze(-1)
        if rows.numel():
            deltas = self._pibt_deltas.to(position.device)
            here = position.reshape(-1, agents, 2).index_select(0, rows)
            asked = proposal.index_select(0, rows)
            desired = here + deltas.index_select(0, asked.flatten()).view_as(here)
            moves = resolve_conflicts(here, desired, asked != STAY)
            env_next = torch.where(moves.unsqueeze(-1), desired, here)
            done = executed_flat.index_select(0, rows)
            executed_next = here + deltas.index_select(0, done.flatten()).view_as(here)
            changed[rows] = (executed_next != desired).any(-1) & (executed_next != env_next).any(-1)
        tensordict.set(self.override_key, (changed & busy).reshape(action.shape).unsqueeze(-1))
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
            f"fallback={self.fallback!r}"
            + (f", pibt_mode={self.pibt_mode!r}" if self.fallback == "pibt" else "")
            + ")"
        )
