"""The PIBT core: one-step multi-AGV planning by priority inheritance with backtracking.

PIBT (Okumura et al., "Priority Inheritance with Backtracking for Iterative Multi-agent Path
Finding", IJCAI 2019) plans one step for all agents at once: agents are visited by decreasing
priority (steps since their last goal, ties broken by a seeded random offset); each takes its best
free candidate cell, and an agent whose candidate is occupied by an unplanned agent lends it its
priority, so the occupant is planned next and must move out of the way (it may not swap back).
If the occupant cannot move, the requester backtracks to its next candidate.

Two RMFS rules make it complete on our warehouses (NOTES section 7):

* (a) **no stranding**: a loaded AGV never steps where its target becomes unreachable under the
  loaded movement rules (aisles plus its own target only);
* (b) **dead-end zones**: loaded-aisle cells outside the 2-core of the loaded-aisle graph (not on
  a cycle) form corridor zones; the corridors that end in the same picking station form one zone
  with that station, and corridor pieces reachable only through stations (pockets) are zones of
  their own. A zone holds at most one loaded AGV (a loaded AGV may not enter a zone another
  loaded AGV occupies or enters this step), a loaded AGV enters a zone only on a move that
  shortens its distance-to-go (no detours into dead ends), and the loaded AGV inside a zone has
  top priority. Without the detour clause an AGV pushed out of the way into a zone it does not
  need outranks its pusher there, comes straight back out and pushes it back: a livelock that
  breaks the progress argument (the highest-priority agent moves along a shortest path).

Candidate order per agent: an external preference (e.g. a Q-network's action values, the
CS-PIBT shield of Veerapaneni et al., ICAPS 2024), then distance-to-go, then a seeded random tie
break. Without a preference this is the planner's distance order.

**Minimal intervention** (``minimal=True``, the shield's default): per env, the joint proposal
(each agent's first legal candidate) is executed unchanged when it is collision-free under the
env's conflict rule and keeps rule (b); otherwise the agents whose proposal holds keep it and
PIBT plans the others around them. Agents in fallback (``top``: stalled, or past an age limit)
order by distance first; an env with such an agent and an unsafe proposal is planned whole, so
PIBT's progress argument applies to them. Idle agents (no task left)
prefer to stay, have the lowest priority and are pushed out of the way when needed. The result
respects :class:`~sdqn_torchrl.envs.RMFSEnv`'s conflict rule exactly (no two agents into one
cell, no swaps, following into a vacated cell only when its occupant moves), so it never collides.

The kernel is compiled with numba (``cache=True``: the first call in a fresh environment
compiles for a few seconds, later processes load the cache); its tables (distances, dead-end
zones) are built once per layout by :class:`~sdqn_torchrl._pibt_tables.PIBTTables`. Neither
module imports ``envs`` nor ``modules`` (they read a layout by duck typing), so transforms may
use them.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from sdqn_torchrl._moves import STAY
from sdqn_torchrl._phases import PHASE_IDLE
from sdqn_torchrl._pibt_tables import INF as _INF
from sdqn_torchrl._pibt_tables import PIBTTables

__all__ = ["PIBTPlanner", "pibt_step"]

_TIER = 1.0e9  # priority offset per tier (idle -1, normal 0, aged 1, loaded in a zone 2)


@numba.njit(cache=True)
def _uniform(rng, n):  # pragma: no cover - compiled
    """xorshift64 step of env ``n``'s stream: a float in [0, 1)."""
    x = rng[n]
    x ^= x << np.uint64(13)
    x ^= x >> np.uint64(7)
    x ^= x << np.uint64(17)
    rng[n] = x
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True)
def _legal(v, tgt, load, t, passable, distance):  # pragma: no cover - compiled
    """May an AGV (``load`` 0/1, target cell ``tgt`` of row ``t``) step into ``v``: the env's
    static rules (walls, loaded AGVs on aisles, the own target) and rule (a) (no stranding)."""
    if v == tgt:
        return True
    if not passable[load, v]:
        return False
    return not (load == 1 and t >= 0 and distance[1, t, v] >= _INF)


@numba.njit(cache=True)
def _shortens(c, v, tgt, target_index, distance):  # pragma: no cover - compiled
    """Does a loaded AGV's step from ``c`` into ``v`` shorten its distance to ``tgt``."""
    t = target_index[tgt]
    return t < 0 or distance[1, t, v] < distance[1, t, c]


@numba.njit(cache=True)
def pibt_step(
    cell,
    target,
    loaded,
    idle,
    priority,
    top,
    preference,
    use_preference,
    rng,
    passable,
    target_index,
    distance,
    zone,
    num_zones,
    offsets,
    minimal=False,
    proposal=None,
    planned=None,
    proposal_zones=None,
    keep_agents=True,
    distance_first=None,
):  # pragma: no cover - compiled
    """One PIBT step for ``N`` envs of ``A`` agents; returns the actions int64 ``[N, A]``.

    Args:
        cell, target: int64 ``[N, A]`` padded flat cells of the agents and their targets.
        loaded, idle: bool ``[N, A]``.
        priority: float64 ``[N, A]`` (steps since the last goal plus a random offset in [0, 1)).
        top: bool ``[N, A]``: agents that get top priority after zone agents (age fallback).
        preference: float64 ``[N, A, 5]``: higher first; used where ``use_preference``.
        use_preference: bool ``[N, A]``: order by the preference, then distance; else distance.
        rng: uint64 ``[N]`` random streams (advanced in place: 5 draws per agent per step).
        passable, target_index, distance, zone, num_zones, offsets: :class:`PIBTTables`.
        minimal: minimal intervention (the shield): per env, the joint proposal (each agent's
            first legal candidate) is executed unchanged when it is collision-free under the
            env's rule and keeps rule (b); otherwise the agents whose proposal holds are kept
            (unless a ``top`` agent is in the env) and PIBT plans the others around them.
            ``top`` agents then order by distance first and by the preference among moves of
            equal distance.
        proposal: int64 ``[N, A]``, filled with each agent's first legal candidate by the
            preference (idle agents included; ``top`` agents' preference, not their distance
            order), or ``None``.
        planned: bool ``[N]``, filled with whether PIBT planned (part of) the env, or ``None``.
        proposal_zones: bool ``[N]``: with ``minimal``, whether env ``n``'s proposal must keep
            rule (b) to be executed unchanged (``False``: only PIBT's own moves keep it);
            ``None``: everywhere.
        keep_agents: with ``minimal``, keep the agents whose proposal holds in an env whose
            joint proposal is unsafe (``False``: PIBT plans that env whole).
        distance_first: bool ``[N]``: in env ``n``, every busy agent orders its candidates by
            distance first and by the preference among moves of equal distance (the preference
            only breaks PIBT's ties); ``proposal`` is still the preference's own first legal
            move. ``None``: nowhere.
    """
    n_envs, n_agents = cell.shape
    size = passable.shape[1]
    actions = np.full((n_envs, n_agents), STAY, dtype=np.int64)
    occupant = np.full(size, -1, dtype=np.int64)  # agent in a cell now
    reserved = np.full(size, -1, dtype=np.int64)  # agent in a cell next step
    zone_count = np.zeros(max(num_zones, 1), dtype=np.int64)
    zone_entrant = np.full(max(num_zones, 1), -1, dtype=np.int64)
    order = np.empty((n_agents, 5), dtype=np.int64)
    nxt = np.empty(n_agents, dtype=np.int64)
    my_zone = np.empty(n_agents, dtype=np.int64)
    key = np.empty(n_agents, dtype=np.float64)
    agents = np.empty(n_agents, dtype=np.int64)
    stack_agent = np.empty(n_agents, dtype=np.int64)
    stack_parent = np.empty(n_agents, dtype=np.int64)
    stack_next = np.empty(n_agents, dtype=np.int64)  # next candidate rank to try
    stack_zone = np.empty(n_agents, dtype=np.int64)  # zone the tried candidate enters, or -1
    score = np.empty(5, dtype=np.float64)
    second = np.empty(5, dtype=np.float64)
    tie = np.empty(5, dtype=np.float64)
    prop = np.empty(n_agents, dtype=np.int64)  # executed-unchanged candidate (top: distance)
    want = np.empty(n_agents, dtype=np.int64)  # its cell
    moving = np.empty(n_agents, dtype=np.bool_)
    fixed = np.empty(n_agents, dtype=np.bool_)
    for n in range(n_envs):
        first = distance_first is not None and distance_first[n]
        # ---- per-agent candidate orders and priorities
        for i in range(n_agents):
            c = cell[n, i]
            occupant[c] = i
            nxt[i] = -1
            z = zone[c] if loaded[n, i] else -1
            my_zone[i] = z
            if z >= 0:
                zone_count[z] += 1
            t = target_index[target[n, i]]
            load = 1 if loaded[n, i] else 0
            for a in range(5):
                tie[a] = _uniform(rng, n)
                v = c + offsets[a]
                if idle[n, i] or t < 0:
                    score[a] = 1.0 if a == STAY else 0.0
                    second[a] = 0.0
                elif (minimal and top[n, i]) or first:
                    # distance first (the progress guarantee only needs a shortest-path move),
                    # the policy's choice among moves of equal distance
                    score[a] = -float(distance[load, t, v])
                    second[a] = preference[n, i, a]
                else:
                    score[a] = preference[n, i, a] if use_preference[n, i] else 0.0
                    second[a] = -float(distance[load, t, v])
            # insertion sort of the 5 actions: score, then second, then tie, all descending
            for a in range(5):
                order[i, a] = a
            for a in range(1, 5):
                b = a
                while b > 0:
                    x, y = order[i, b], order[i, b - 1]
                    better = score[x] > score[y] or (
                        score[x] == score[y]
                        and (second[x] > second[y] or (second[x] == second[y] and tie[x] > tie[y]))
                    )
                    if not better:
                        break
                    order[i, b], order[i, b - 1] = y, x
                    b -= 1
            if idle[n, i]:
                tier = -1.0
            elif my_zone[i] >= 0:
                tier = 2.0
            elif top[n, i]:
                tier = 1.0
            else:
                tier = 0.0
            key[i] = tier * _TIER + priority[n, i]
        # agents by decreasing key: a stable insertion sort (A is small, and numba's generic
        # argsort would add seconds to the compile time)
        for i in range(n_agents):
            agents[i] = i
        for i in range(1, n_agents):
            b = i
            while b > 0 and key[agents[b]] > key[agents[b - 1]]:
                agents[b], agents[b - 1] = agents[b - 1], agents[b]
                b -= 1
        if minimal or proposal is not None:
            # ---- the proposals: each agent's first legal candidate (the env's static rules
            # and rule (a); occupancy is left to the conflict check)
            has_top = False
            for i in range(n_agents):
                c, tgt = cell[n, i], target[n, i]
                ld = 1 if loaded[n, i] else 0
                t = target_index[tgt]
                if idle[n, i] or t < 0:
                    # idle: the preference itself, stay first among equals (PIBT would stay)
                    best_a = STAY
                    best_v = preference[n, i, STAY] if use_preference[n, i] else 0.0
                    for a in range(4):
                        p = preference[n, i, a] if use_preference[n, i] else 0.0
                        if p > best_v and _legal(c + offsets[a], tgt, ld, t, passable, distance):
                            best_a, best_v = a, p
                    net_a = best_a
                    prop[i] = best_a
                else:
                    prop[i] = STAY
                    for r in range(5):
                        a = order[i, r]
                        if a == STAY or _legal(c + offsets[a], tgt, ld, t, passable, distance):
                            prop[i] = a
                            break
                    net_a = prop[i]
                    if top[n, i] or first:
                        has_top = has_top or top[n, i]
                        # the policy's own proposal, for the caller's override count
                        best_v = -np.inf
                        for r in range(5):
                            a = order[i, r]
                            if a == STAY or _legal(c + offsets[a], tgt, ld, t, passable, distance):
                                p = preference[n, i, a]
                                if p > best_v:
                                    best_v, net_a = p, a
                if proposal is not None:
                    proposal[n, i] = net_a
                want[i] = c + offsets[prop[i]]
                moving[i] = prop[i] != STAY
        if minimal:
            # ---- the env's conflict rule on the proposals (the fixpoint of
            # sdqn_torchrl._moves.resolve_conflicts): blocked movers are not "ok"
            for _ in range(n_agents + 1):
                changed = False
                for i in range(n_agents):
                    if not moving[i]:
                        continue
                    for j in range(n_agents):
                        if j == i:
                            continue
                        end_j = want[j] if moving[j] else cell[n, j]
                        swap = moving[j] and want[j] == cell[n, i] and want[i] == cell[n, j]
                        if end_j == want[i] or swap:
                            moving[i] = False
                            changed = True
                            break
                if not changed:
                    break
            for i in range(n_agents):
                fixed[i] = prop[i] == STAY or moving[i]
            # rule (b) on the proposals: a loaded AGV enters no zone that holds or gets another,
            # nor one it does not need (a detour)
            for i in range(n_agents):
                strict = proposal_zones is None or proposal_zones[n]
                if strict and fixed[i] and prop[i] != STAY and loaded[n, i]:
                    z = zone[want[i]]
                    if z >= 0 and z != my_zone[i]:
                        if zone_count[z] > 0 or not _shortens(
                            cell[n, i], want[i], target[n, i], target_index, distance
                        ):
                            fixed[i] = False
                        else:
                            for j in range(n_agents):
                                if (
                                    j != i
                                    and moving[j]
                                    and loaded[n, j]
                                    and zone[want[j]] == z
                                    and my_zone[j] != z
                                ):
                                    fixed[i] = False
                                    break
            clean = True
            for i in range(n_agents):
                clean = clean and fixed[i]
            if not clean:
                if has_top or not keep_agents:
                    # a stalled agent: PIBT plans the whole env (its completeness argument)
                    for i in range(n_agents):
                        fixed[i] = False
                else:
                    # idle agents are not kept (PIBT pushes them out of the way for free), and
                    # kept agents must not rely on a replanned one: a kept move into the cell
                    # of an agent that is replanned is dropped too (fixpoint)
                    for i in range(n_agents):
                        if idle[n, i]:
                            fixed[i] = False
                    for _ in range(n_agents + 1):
                        changed = False
                        for i in range(n_agents):
                            if fixed[i] and prop[i] != STAY:
                                k = occupant[want[i]]
                                if k >= 0 and k != i and not fixed[k]:
                                    fixed[i] = False
                                    changed = True
                        if not changed:
                            break
            if planned is not None:
                planned[n] = not clean
            for i in range(n_agents):
                if fixed[i]:
                    v = want[i]
                    nxt[i] = v
                    reserved[v] = i
                    if prop[i] != STAY and loaded[n, i]:
                        z = zone[v]
                        if z >= 0 and z != my_zone[i]:
                            zone_entrant[z] = i
        # ---- PIBT with an explicit stack (numba and deep recursion do not mix)
        for root in agents:
            if nxt[root] >= 0:
                continue
            depth = 0
            stack_agent[0], stack_parent[0], stack_next[0], stack_zone[0] = root, -1, 0, -1
            child_ok = False
            returning = False
            while depth >= 0:
                i = stack_agent[depth]
                if returning:
                    returning = False
                    if child_ok:
                        depth -= 1
                        returning = True
                        continue
                    # the pushed agent could not move: it stays in the cell we wanted
                    if stack_zone[depth] >= 0:
                        zone_entrant[stack_zone[depth]] = -1
                    stack_zone[depth] = -1
                c, tgt, parent = cell[n, i], target[n, i], stack_parent[depth]
                pushed = False
                found = False
                while stack_next[depth] < 5:
                    a = order[i, stack_next[depth]]
                    stack_next[depth] += 1
                    v = c + offsets[a]
                    enter = -1
                    if a != STAY:
                        if v != tgt:
                            if not passable[1 if loaded[n, i] else 0, v]:
                                continue
                            if loaded[n, i]:
                                t = target_index[tgt]
                                if t >= 0 and distance[1, t, v] >= _INF:
                                    continue  # rule (a): the target would be unreachable
                        if loaded[n, i]:
                            z = zone[v]
                            if z >= 0 and z != my_zone[i]:
                                if zone_count[z] > 0 or zone_entrant[z] >= 0:
                                    continue  # rule (b): the zone holds a loaded AGV already
                                if not _shortens(c, v, tgt, target_index, distance):
                                    continue  # rule (b): no detour into a dead end
                                enter = z
                    if reserved[v] >= 0:
                        continue
                    if parent >= 0 and v == cell[n, parent]:
                        continue  # no swap with the agent that pushed us
                    reserved[v] = i
                    nxt[i] = v
                    if enter >= 0:
                        zone_entrant[enter] = i
                    stack_zone[depth] = enter
                    k = occupant[v]
                    if k >= 0 and k != i and nxt[k] < 0:
                        depth += 1
                        stack_agent[depth], stack_parent[depth] = k, i
                        stack_next[depth], stack_zone[depth] = 0, -1
                        pushed = True
                        break
                    found = True
                    break
                if pushed:
                    continue
                if not found:
                    # no candidate: stay (the own cell is always free for an unplanned agent)
                    nxt[i] = c
                    reserved[c] = i
                child_ok = found
                depth -= 1
                returning = True
        # ---- actions, and clean the per-env scratch
        for i in range(n_agents):
            c = cell[n, i]
            for a in range(5):
                if c + offsets[a] == nxt[i]:
                    actions[n, i] = a
                    break
            occupant[c] = -1
            reserved[nxt[i]] = -1
            if my_zone[i] >= 0:
                zone_count[my_zone[i]] = 0
        for z in range(zone_entrant.size):
            zone_entrant[z] = -1
    return actions


class PIBTPlanner:
    """PIBT tables, per-env priority state and the kernel call, for torch batches.

    The priority state (steps since each agent's last goal, a random offset per agent, a random
    stream per env) follows the stream of observations it is called on: an env whose
    ``job_steps`` is 0 starts afresh (full or partial resets), an agent whose ``goal_reached``
    is set restarts its count. A different batch size restarts every env.

    Args:
        layout: a :class:`~sdqn_torchrl.envs.WarehouseLayout`.
        seed: seed of the random offsets and tie breaks.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0)
        >>> planner = PIBTPlanner(env.layout, seed=0)
        >>> td = env.reset()
        >>> a = td["agents"]
        >>> planner(a["position"], a["target"], a["loaded"], a["phase"], a["goal_reached"],
        ...         td["job_steps"]).shape
        torch.Size([2, 4])
    """

    def __init__(self, layout, seed: int = 0) -> None:
        self.tables = PIBTTables.from_layout(layout)
        self.seed = int(seed)
        self._gen = np.random.default_rng(self.seed)
        self._shape: tuple[int, int] | None = None

    def _restart(self, rows: np.ndarray) -> None:
        """Fresh priority state for envs ``rows``."""
        k = int(rows.size)
        if k == 0:
            return
        a = self._shape[1]
        self.elapsed[rows] = 0
        self.stalled[rows] = 0
        self.distrust[rows] = False
        self.latched[rows] = False
        self.best[rows] = np.iinfo(np.int64).max
        self.offset[rows] = self._gen.random((k, a))
        self.rng[rows] = self._gen.integers(1, 2**63, size=k, dtype=np.uint64)

    def distance_to_go(
        self, cell: np.ndarray, target_cell: np.ndarray, load: np.ndarray
    ) -> np.ndarray:
        """Moves to the target int64 ``[N, A]`` (padded flat cells; 0 where no target)."""
        t = self.tables
        row = t.target_index[target_cell]
        dist = t.distance[load.astype(np.int64), np.maximum(row, 0), cell].astype(np.int64)
        return np.where(row >= 0, dist, 0)

    def __call__(
        self,
        position: torch.Tensor,
        target: torch.Tensor,
        loaded: torch.Tensor,
        phase: torch.Tensor,
        goal_reached: torch.Tensor | None,
        job_steps: torch.Tensor | None,
        preference: torch.Tensor | None = None,
        age_fallback: int | None = None,
        stall_fallback: int | None = None,
        minimal: bool = False,
        proposal_zones: bool | str = True,
        keep_agents: bool = True,
        distance_first: bool = False,
    ) -> torch.Tensor:
        """Actions int64 ``[*B, A]`` on ``position``'s device.

        After the call, ``last_top`` (bool ``[N, A]``: agents in fallback), ``last_proposal``
        (int64 ``[N, A]``: each agent's first legal action by the preference, see
        :func:`pibt_step`) and ``last_planned`` (bool ``[N]``: envs PIBT planned) describe it.

        Args:
            position, target: int ``[*B, A, 2]`` (row, col).
            loaded: bool ``[*B, A(, 1)]``; phase: int ``[*B, A(, 1)]`` (3 = idle).
            goal_reached: bool ``[*B, A(, 1)]``: agents that reached a target on the last step,
                or ``None``.
            job_steps: int ``[*B(, 1)]``: 0 marks a fresh job, or ``None``.
            preference: float ``[*B, A, K]`` (``K`` = 4 or 5, higher first), or ``None`` for the
                distance order. With ``K = 4`` "stay" ranks after every move.
            age_fallback: agents more than this many steps past their last goal use the
                distance order and get top priority (after loaded AGVs in zones).
            stall_fallback: agents whose distance-to-go has not improved on its best since
                their last goal for more than this many steps use the distance order and get
                top priority until their next goal (a stall, not a long leg, triggers it).
            minimal: minimal intervention (see :func:`pibt_step`): execute a joint proposal
                that is already safe, plan only where it is not.
            proposal_zones: with ``minimal``, whether a proposal must keep rule (b) too
                (``True``/``False``), or ``"after_stall"``: only in envs where an agent has
                stalled (``stall_fallback``) since the job started.
            keep_agents: with ``minimal``, whether agents whose proposal holds are kept when
                their env's joint proposal is unsafe (else PIBT plans that env whole).
            distance_first: order every busy agent's candidates by distance-to-go first, the
                preference breaking ties only (PIBT with learned tie-breaks). That is PIBT's own
                behaviour, including its rare deadlocks on dead-end zones, so in an env in which
                an agent has stalled for more than ``4 * stall_fallback`` steps (fallback
                included) every agent follows the preference again, without the stall
                fallback, until that agent makes progress (no completeness argument: an
                escape that works on the fleets measured, not a proof).
        """
        lead = position.shape[:-2]
        n_agents = position.shape[-2]
        device = position.device
        pos = position.reshape(-1, n_agents, 2).cpu().numpy().astype(np.int64)
        n_envs = pos.shape[0]
        wp = self.tables.width + 2
        cell = (pos[..., 0] + 1) * wp + pos[..., 1] + 1
        tgt = target.reshape(-1, n_agents, 2).cpu().numpy().astype(np.int64)
        target_cell = (tgt[..., 0] + 1) * wp + tgt[..., 1] + 1
        load = loaded.reshape(n_envs, n_agents).cpu().numpy().astype(np.bool_)
        idle = phase.reshape(n_envs, n_agents).cpu().numpy() == PHASE_IDLE
        goal = np.zeros((n_envs, n_agents), dtype=np.bool_)
        if self._shape != (n_envs, n_agents):
            self._shape = (n_envs, n_agents)
            self.elapsed = np.zeros((n_envs, n_agents), dtype=np.int64)
            self.stalled = np.zeros((n_envs, n_agents), dtype=np.int64)
            self.best = np.zeros((n_envs, n_agents), dtype=np.int64)
            self.latched = np.zeros((n_envs, n_agents), dtype=np.bool_)
            self.distrust = np.zeros(n_envs, dtype=np.bool_)
            self.offset = np.zeros((n_envs, n_agents), dtype=np.float64)
            self.rng = np.zeros(n_envs, dtype=np.uint64)
            self._restart(np.arange(n_envs))
        else:
            self.elapsed += 1
            self.stalled += 1
            if goal_reached is not None:
                goal = goal_reached.reshape(n_envs, n_agents).cpu().numpy().astype(np.bool_)
                self.elapsed[goal] = 0
            if job_steps is not None:
                fresh = job_steps.reshape(n_envs, -1)[:, 0].cpu().numpy() == 0
                self._restart(np.flatnonzero(fresh))
        # progress since the last goal: the best distance-to-go and steps since it improved
        # (a goal, or idling, starts afresh; a latched agent stays in fallback until its goal)
        dist = self.distance_to_go(cell, target_cell, load)
        start = goal | idle
        improved = start | (dist < self.best)
        self.best = np.where(start, dist, np.minimum(self.best, dist))
        self.stalled[improved] = 0
        self.latched &= ~start
        if preference is None:
            pref = np.zeros((n_envs, n_agents, 5), dtype=np.float64)
            use = np.zeros((n_envs, n_agents), dtype=np.bool_)
        else:
            pref = preference.detach().reshape(n_envs, n_agents, -1).float().cpu().numpy()
            pref = pref.astype(np.float64)
            if pref.shape[-1] == 4:
                pref = np.concatenate([pref, np.full((n_envs, n_agents, 1), -np.inf)], -1)
            elif pref.shape[-1] != 5:
                raise ValueError(
                    f"PIBT preference must have 4 or 5 action values per agent, got "
                    f"{pref.shape[-1]}"
                )
            use = np.ones((n_envs, n_agents), dtype=np.bool_)
        top = np.zeros((n_envs, n_agents), dtype=np.bool_)
        if age_fallback is not None:
            top |= self.elapsed > int(age_fallback)
        if stall_fallback is not None:
            self.latched |= self.stalled > int(stall_fallback)
            top |= self.latched
        top &= ~idle
        first = None
        if distance_first:
            first = np.ones(n_envs, dtype=np.bool_)
            if stall_fallback is not None:
                # a frozen env (PIBT's own deadlock): the policy's order, no fallback, until
                # the stalled agent makes progress
                escape = (self.stalled > 4 * int(stall_fallback)).any(-1)
                first &= ~escape
                top[escape] = False
        self.last_distance_first = first
        use = use & ~top
        if proposal_zones == "after_stall":
            self.distrust |= self.latched.any(-1)
            zones_per_env = self.distrust.copy()
        elif isinstance(proposal_zones, bool | np.bool_):
            zones_per_env = np.full(n_envs, bool(proposal_zones), dtype=np.bool_)
        else:
            raise ValueError(
                f"proposal_zones must be True, False or 'after_stall', got {proposal_zones!r}"
            )
        proposal = np.full((n_envs, n_agents), STAY, dtype=np.int64)
        planned = np.ones(n_envs, dtype=np.bool_)
        t = self.tables
        actions = pibt_step(
            cell,
            target_cell,
            load,
            idle,
            self.elapsed + self.offset,
            top,
            pref,
            use,
            self.rng,
            t.passable,
            t.target_index,
            t.distance,
            t.zone,
            t.num_zones,
            t.offsets,
            bool(minimal),
            proposal,
            planned,
            zones_per_env,
            bool(keep_agents),
            first,
        )
        self.last_top = top
        self.last_proposal = proposal
        self.last_planned = planned
        return torch.from_numpy(actions).to(device).reshape(*lead, n_agents)
