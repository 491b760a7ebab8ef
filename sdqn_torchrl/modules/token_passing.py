"""Token passing: prioritised space-time planning for the RMFS fleet, a reference planner.

Each AGV that reaches the end of its plan takes the token (in agent order) and plans, with
cooperative A* through a space-time reservation table holding every other AGV's plan, a
collision-free path for its next legs: to the pod, or, from the pod, to the station *and back*
as one path (the station is a waypoint, never a place where an AGV parks, so the one-lane
station corridors never hold two AGVs that cannot pass). As in token passing (Ma et al., AAMAS
2017), an AGV whose plan ends holds its end cell from then on until it plans again, and a plan
may only end in a cell no other plan visits later, so the plans stay consistent whatever order
AGVs plan in: the fleet never collides, and on the shipped and generated block maps it finished
every job measured (``results/planner_job.md``; Ma et al. prove completeness for "well-formed"
instances, where endpoints never block each other's routes).

With ``zone_rule=True`` the plans also keep the PIBT shield's dead-end-zone rule (rule (b) of
:mod:`sdqn_torchrl._pibt`, the same zones): loaded plans reserve zones per time step, so a
zone never holds two loaded AGVs and the strict shield
(:class:`~sdqn_torchrl.transforms.SafetyFilter` ``fallback="pibt"``) executes the plans as they
are. Planner name ``token_passing_zones`` (:func:`~sdqn_torchrl.modules.make_planner`, and a
DAgger teacher).

The search is a numba kernel over the env batch (no Python loop over environments or agents;
:mod:`sdqn_torchrl.modules._token_passing_kernels`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl._moves import ACTION_DELTAS
from sdqn_torchrl._pibt_tables import grid_zones
from sdqn_torchrl.envs.layout import AISLE, POD, STATION, WarehouseLayout
from sdqn_torchrl.modules._token_passing_kernels import INF, bfs_fields, safe_parking, tp_step

__all__ = ["TokenPassingPolicy"]

_NestedKey = str | tuple[str, ...]


# ---------------------------------------------------------------------------- the policy
class TokenPassingPolicy(TensorDictModuleBase):
    """Token passing with a space-time reservation table: a collision-free reference planner.

    Every AGV follows a plan found by cooperative (space-time) A* against the plans of all the
    others; a new plan is made when the last one ends (the AGV reached its target and got its
    next leg). Plans respect the env's movement rules exactly: unloaded AGVs drive under pod
    spots, loaded ones use aisles and their own target only, stations are entered only as the
    target; no two AGVs are in one cell at a time and no two swap cells, while following an AGV
    into the cell it leaves is allowed (the env's conflict rules). A loaded AGV never steps where
    its target is unreachable (the distance heuristic prunes such cells), so it never strands.

    **Token passing rules** (Ma et al., "Lifelong Multi-Agent Path Finding for Online Pickup
    and Delivery Tasks", AAMAS 2017). When its plan ends an AGV *holds* its end cell until it
    plans again; a plan may pass neither a held cell nor another plan's cell at the same time,
    nor swap with another plan, and it may only *end* in a cell that no other plan visits
    later. Plans are made in agent order; an AGV that finds no plan (within ``horizon`` steps
    and ``max_expansions`` search nodes) holds its cell and tries again next step. Delivery and
    return are one plan (pod -> station -> the same pod spot): the station is a waypoint, so
    an AGV never waits for its next leg inside a one-lane station corridor.

    **Dead-end zones** (``zone_rule=True``). Token passing's reservations alone let several
    loaded AGVs share a station zone (safe by the reservations), which the strict PIBT shield
    forbids: it stops one, the plan breaks, and the replanned fleet enters the zone again. With
    the rule, a loaded plan may not be inside a zone at a step at which another loaded plan is
    inside it, nor enter it at a step right after another loaded plan was inside (the shield
    checks the zone as it is *before* the move); a loaded AGV holding its end cell inside a zone
    holds the zone, and a loaded plan may only end inside a zone no other loaded plan visits
    later. Loaded AGVs then queue for the stations outside the zones, which costs some action
    length against plain token passing but lets a shielded fleet keep the plan. Off by default
    (plain token passing is the shorter planner on its own). A long queue can still make an
    AGV wait longer than the shield's stall limit (``pibt_stall_fallback``), after which the
    shield drives it by distance; the zone rule itself is never the cause of an override.

    **Parking** (idle AGVs, no task left): an idle AGV holds its cell for good only if it is a
    pod spot whose pod was already served (no task targets it again, loaded AGVs never enter
    it) and whose occupation leaves every other cell reachable for unloaded AGVs (not an
    articulation cell of the unloaded graph). AGVs go idle where they return their last pod,
    which satisfies this on every block map with pods next to aisles; otherwise (more AGVs
    than pods, or a cut cell) the idle AGV drives to the nearest free such spot, and holds
    where it is while none can be reached.

    The planner keeps the plans between calls (one policy per env batch). It detects a new job
    (``job_steps`` 0), a skipped step or an AGV off its plan (e.g. a safety filter changed an
    action) and then replans that warehouse from scratch, so it acts from any state.

    Args:
        layout: the warehouse (name, path or :class:`WarehouseLayout`).
        horizon: longest plan in steps (the reservation table's time window); default
            ``8 * (H + W)``.
        max_expansions: search nodes per plan before giving up for this step.
        zone_rule: plan with the dead-end-zone rule (at most one loaded AGV per zone, see
            above), so the plans pass the strict PIBT shield unchanged.
        device: accepted for symmetry with the other planners (the kernel runs on the CPU; the
            actions are returned on the input's device).
        position_key / target_key / loaded_key / phase_key / job_steps_key / out_key: the env's
            key names (defaults: :class:`~sdqn_torchrl.envs.RMFSEnv`).

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> from sdqn_torchrl.evaluation import evaluate_policy
        >>> env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0)
        >>> m = evaluate_policy(env, TokenPassingPolicy(env.layout), detect_cycles=False)
        >>> m.finished, sum(m.collisions)
        ([True, True], 0)
    """

    def __init__(
        self,
        layout: str | WarehouseLayout = "paper",
        horizon: int | None = None,
        max_expansions: int = 100_000,
        zone_rule: bool = False,
        device: torch.device | str = "cpu",
        position_key: _NestedKey = ("agents", "position"),
        target_key: _NestedKey = ("agents", "target"),
        loaded_key: _NestedKey = ("agents", "loaded"),
        phase_key: _NestedKey = ("agents", "phase"),
        job_steps_key: _NestedKey = "job_steps",
        out_key: _NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        self.layout = WarehouseLayout.load(layout)
        height, width = self.layout.shape
        self.horizon = int(horizon if horizon is not None else 8 * (height + width))
        if not 2 <= self.horizon < 65535:
            raise ValueError(f"horizon must be in [2, 65535) steps, got {self.horizon}")
        if max_expansions < 1:
            raise ValueError(f"max_expansions must be positive, got {max_expansions}")
        self.max_expansions = int(max_expansions)
        self.device = torch.device(device)
        self.position_key, self.target_key, self.loaded_key = position_key, target_key, loaded_key
        self.phase_key, self.job_steps_key, self.out_key = phase_key, job_steps_key, out_key
        self.in_keys: Sequence[_NestedKey] = [
            position_key,
            target_key,
            loaded_key,
            phase_key,
            job_steps_key,
        ]
        self.out_keys: Sequence[_NestedKey] = [out_key]

        grid = self.layout.grid.numpy()
        cells = height * width
        nbr = np.full((cells, 5), -1, np.int32)
        for a, (dr, dc) in enumerate(ACTION_DELTAS):
            for r in range(height):
                for c in range(width):
                    if 0 <= r + dr < height and 0 <= c + dc < width:
                        nbr[r * width + c, a] = (r + dr) * width + c + dc
        flat = grid.reshape(-1)
        self._nbr = nbr
        self._passable = np.stack([(flat == AISLE) | (flat == POD), flat == AISLE])
        # distance fields only towards cells that can be targets: pod spots and stations
        targets = np.flatnonzero((flat == POD) | (flat == STATION)).astype(np.int32)
        self._tindex = np.full(cells, -1, np.int32)
        self._tindex[targets] = np.arange(targets.size, dtype=np.int32)
        self._dist = np.stack(
            [bfs_fields(nbr, self._passable, targets, flag) for flag in (0, 1)]
        ).astype(np.int32)
        self._is_pod = flat == POD
        self._safe_park = safe_parking(nbr, self._passable, self._is_pod)
        self.zone_rule = bool(zone_rule)
        zone, num_zones = grid_zones(self.layout)
        if not self.zone_rule:
            zone, num_zones = np.full(cells, -1), 0  # no cell is in a zone: the rule is off
        self._zone = zone.astype(np.int32)
        self._num_zones = max(int(num_zones), 1)
        span = self.horizon * 2 * cells
        self._seen = np.zeros(span, np.int32)
        self._parent = np.zeros(span, np.int32)
        self._stamp = np.zeros(1, np.int64)
        capacity = 5 * self.max_expansions + 8
        self._heap_key = np.zeros(capacity, np.int64)
        self._heap_val = np.zeros(capacity, np.int32)
        #: counters: searches, warehouse (re)starts, failed searches (retried next step)
        self.stats = np.zeros(3, np.int64)
        self._state: dict | None = None

    def reset_state(self) -> None:
        """Forget every plan (the next call plans every warehouse from scratch)."""
        self._state = None

    def _ensure_state(self, n: int, agents: int) -> dict:
        state = self._state
        if state is not None and state["pos_shape"] == (n, agents):
            return state
        cells = self.layout.num_cells
        horizon = self.horizon
        self._state = state = {
            "pos_shape": (n, agents),
            "res_t": np.full((n, horizon, cells), -1, np.int32),
            "res_a": np.zeros((n, horizon, cells), np.int16),
            "hold_from": np.full((n, cells), INF, np.int32),
            "hold_by": np.zeros((n, cells), np.int16),
            "zres_t": np.full((n, horizon, self._num_zones), -1, np.int32),
            "zres_a": np.zeros((n, horizon, self._num_zones), np.int16),
            "zhold_from": np.full((n, self._num_zones), INF, np.int32),
            "zhold_by": np.zeros((n, self._num_zones), np.int16),
            "paths": np.zeros((n, agents, horizon + 1), np.int32),
            "p_t0": np.zeros((n, agents), np.int32),
            "p_len": np.zeros((n, agents), np.int32),
            "hold_cell": np.full((n, agents), -1, np.int32),
            "pod_of": np.full((n, agents), -1, np.int32),
            "prev_phase": np.full((n, agents), -1, np.int32),
            "prev_target": np.zeros((n, agents), np.int32),
            "last_t": np.full(n, -2, np.int32),
            "retired": np.zeros((n, cells), np.bool_),
        }
        return state

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pos = tensordict.get(self.position_key)
        lead, agents = pos.shape[:-2], pos.shape[-2]
        if agents >= 32767:
            raise ValueError(f"TokenPassingPolicy supports up to 32766 AGVs, got {agents}")
        n = int(torch.Size(lead).numel())
        width = self.layout.shape[1]

        def cells(key):
            xy = tensordict.get(key).reshape(n, agents, 2).cpu().numpy()
            return (xy[..., 0] * width + xy[..., 1]).astype(np.int32)

        loaded = tensordict.get(self.loaded_key).reshape(n, agents).cpu().numpy()
        phase = tensordict.get(self.phase_key).reshape(n, agents).cpu().numpy().astype(np.int32)
        steps = tensordict.get(self.job_steps_key).reshape(n).cpu().numpy().astype(np.int32)
        if agents > 1 and self.horizon * 2 * self.layout.num_cells >= 2**31:
            raise ValueError("horizon * 2 * cells must stay below 2**31: lower horizon")
        s = self._ensure_state(n, agents)
        action = np.empty((n, agents), np.int64)
        tp_step(
            cells(self.position_key), cells(self.target_key), loaded.astype(np.bool_), phase, steps,
            self._nbr, self._passable, self._tindex, self._dist, self._safe_park, self._zone,
            s["res_t"], s["res_a"], s["hold_from"], s["hold_by"], s["zres_t"], s["zres_a"],
            s["zhold_from"], s["zhold_by"], s["paths"], s["p_t0"], s["p_len"], s["hold_cell"],
            s["pod_of"], s["prev_phase"], s["prev_target"], s["last_t"], s["retired"],
            self._seen, self._parent, self._stamp, self._heap_key, self._heap_val,
            self.max_expansions, action, self.stats,
        )  # fmt: skip
        out = torch.from_numpy(action).to(pos.device).reshape(*lead, agents)
        tensordict.set(self.out_key, out)
        return tensordict
