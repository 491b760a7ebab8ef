"""The compiled kernels of :class:`~sdqn_torchrl.modules.TokenPassingPolicy`.

Distance fields, safe parking cells and one token-passing step over the env batch: cooperative
space-time A* against a reservation table, with numba (``cache=True``). No Python loop over
environments or agents runs outside these kernels.

With the dead-end-zone rule (``zone[c] >= 0`` for zone cells; all -1 turns it off) a second
table reserves zones per time step for loaded plans: a loaded plan marks its zone at every step
it is inside and at the step *before* it enters (the PIBT shield lets a loaded AGV enter a zone
only if no other loaded AGV is in it at that step, so two visits need a free step between
them), and a loaded AGV that holds its end cell inside a zone holds the zone. No two loaded
plans mark one zone at one step, which is exactly rule (b) of :mod:`sdqn_torchrl._pibt`.
"""

from __future__ import annotations

import numba
import numpy as np

from sdqn_torchrl._moves import STAY
from sdqn_torchrl._phases import PHASE_IDLE, PHASE_RETURN, PHASE_TO_POD, PHASE_TO_STATION

__all__ = ["INF", "bfs_fields", "safe_parking", "tp_step"]

INF = 1 << 29  # unreachable distance / "no hold"


@numba.njit(cache=True)
def bfs_fields(nbr, passable, targets, loaded):
    """``[K, C]`` moves from every cell to each target (entered cells passable or the target)."""
    num_cells = nbr.shape[0]
    out = np.full((targets.shape[0], num_cells), INF, np.int32)
    queue = np.empty(num_cells, np.int32)
    for k in range(targets.shape[0]):
        target = targets[k]
        out[k, target] = 0
        queue[0] = target
        head, tail = 0, 1
        while head < tail:
            u = queue[head]
            head += 1
            # a cell is a step of a path only if it may be entered (the start need not be)
            if u != target and not passable[loaded, u]:
                continue
            for a in range(4):
                v = nbr[u, a]
                if v >= 0 and out[k, v] == INF:
                    out[k, v] = out[k, u] + 1
                    queue[tail] = v
                    tail += 1
    return out


@numba.njit(cache=True)
def safe_parking(nbr, passable, is_pod):
    """Pod spots whose occupation leaves every other unloaded-passable cell connected."""
    num_cells = nbr.shape[0]
    safe = np.zeros(num_cells, np.bool_)
    total = 0
    for c in range(num_cells):
        if passable[0, c]:
            total += 1
    seen = np.zeros(num_cells, np.bool_)
    queue = np.empty(num_cells, np.int32)
    for p in range(num_cells):
        if not is_pod[p]:
            continue
        seen[:] = False
        seen[p] = True
        start = -1
        for c in range(num_cells):
            if passable[0, c] and c != p:
                start = c
                break
        if start < 0:
            continue
        seen[start] = True
        queue[0] = start
        head, tail = 0, 1
        while head < tail:
            u = queue[head]
            head += 1
            for a in range(4):
                v = nbr[u, a]
                if v >= 0 and passable[0, v] and not seen[v]:
                    seen[v] = True
                    queue[tail] = v
                    tail += 1
        safe[p] = tail == total - 1
    return safe


@numba.njit(cache=True, inline="always")
def _push(heap_key, heap_val, size, key, val):
    i = size
    heap_key[i] = key
    heap_val[i] = val
    while i > 0:
        parent = (i - 1) >> 1
        if heap_key[parent] <= heap_key[i]:
            break
        heap_key[parent], heap_key[i] = heap_key[i], heap_key[parent]
        heap_val[parent], heap_val[i] = heap_val[i], heap_val[parent]
        i = parent
    return size + 1


@numba.njit(cache=True, inline="always")
def _pop(heap_key, heap_val, size):
    val = heap_val[0]
    size -= 1
    heap_key[0] = heap_key[size]
    heap_val[0] = heap_val[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and heap_key[left + 1] < heap_key[left]:
            child = left + 1
        if heap_key[i] <= heap_key[child]:
            break
        heap_key[child], heap_key[i] = heap_key[i], heap_key[child]
        heap_val[child], heap_val[i] = heap_val[i], heap_val[child]
        i = child
    return val, size


@numba.njit(cache=True)
def _free_after(res_t, res_a, hold_from, hold_by, b, cell, agent, t, horizon):
    """Last time ``>= t`` another agent's plan visits ``cell`` (-1: none); ``INF`` if held."""
    if hold_from[b, cell] < INF and hold_by[b, cell] != agent:
        return INF
    last = -1
    for s in range(horizon):
        tt = res_t[b, s, cell]
        if tt >= t and res_a[b, s, cell] != agent and tt > last:
            last = tt
    return last


@numba.njit(cache=True, inline="always")
def _zone_taken(zres_t, zres_a, zhold_from, zhold_by, b, z, agent, tau, horizon):
    """Does another loaded plan (or hold) occupy zone ``z`` at step ``tau``?"""
    s = tau % horizon
    if zres_t[b, s, z] == tau and zres_a[b, s, z] != agent:
        return True
    return zhold_from[b, z] <= tau and zhold_by[b, z] != agent


@numba.njit(cache=True)
def _zone_free_after(zres_t, zres_a, zhold_from, zhold_by, b, z, agent, t, horizon):
    """Last step ``>= t`` another loaded plan marks zone ``z`` (-1: none); ``INF`` if held."""
    if zhold_from[b, z] < INF and zhold_by[b, z] != agent:
        return INF
    last = -1
    for s in range(horizon):
        tt = zres_t[b, s, z]
        if tt >= t and zres_a[b, s, z] != agent and tt > last:
            last = tt
    return last


@numba.njit(cache=True)
def _search(
    b, agent, start, t, nseg, tg0, tg1, ld0, ld1, park_goal,
    nbr, passable, tindex, dist, res_t, res_a, hold_from, hold_by,
    zone, zres_t, zres_a, zhold_from, zhold_by,
    seen, parent, stamp, heap_key, heap_val, max_expansions, path_out,
):  # fmt: skip
    """Earliest-arrival space-time A* for one agent; returns the path length (cells) or -1.

    Segments: ``nseg`` 1 (to ``tg0``) or 2 (to the waypoint ``tg0``, then ``tg1``); ``ld*``
    are the load flags of the segments (movement rules). ``park_goal`` (``[C]`` bool, or empty)
    replaces the target by "any such cell" with a zero heuristic (parking). Loaded moves keep
    the zone reservations (``zone``, ``zres_*``, ``zhold_*``; see the module docstring).
    """
    horizon = res_t.shape[1]
    num_cells = nbr.shape[0]
    parking = park_goal.shape[0] > 0
    final = tg1 if nseg == 2 else tg0
    last_goal = -1
    if not parking:
        last_goal = _free_after(res_t, res_a, hold_from, hold_by, b, final, agent, t, horizon)
        if last_goal >= INF:
            return -1
    # a start inside a zone another loaded AGV occupies as well (a state no zone-aware plan
    # leads to, e.g. after foreign moves): moves inside that zone are exempt, so it can leave
    exempt = -1
    z0 = zone[start]
    if (
        ld0 == 1
        and z0 >= 0
        and _zone_taken(zres_t, zres_a, zhold_from, zhold_by, b, z0, agent, t, horizon)
    ):
        exempt = z0
    # a loaded plan that ends inside a zone holds it from then on: no other loaded plan may
    # visit the zone later (the zone version of the end rule)
    end_zone = -1
    last_zone = -1
    if not parking and (ld1 if nseg == 2 else ld0) == 1 and zone[final] >= 0:
        end_zone = zone[final]
        if end_zone == exempt:
            end_zone = -1
        else:
            last_zone = _zone_free_after(
                zres_t, zres_a, zhold_from, zhold_by, b, end_zone, agent, t, horizon
            )
            if last_zone >= INF:
                return -1
    between = 0  # waypoint -> final distance, added to the first segment's heuristic
    if nseg == 2:
        between = dist[ld1, tindex[tg1], tg0]
    if parking:
        h = 0
    else:
        h = dist[ld0, tindex[tg0], start] + between
    if h >= INF or h >= horizon:
        return -1
    size = 0
    idx0 = start  # (rel 0, seg 0, start)
    seen[idx0] = stamp
    parent[idx0] = -1
    size = _push(heap_key, heap_val, size, np.int64(h) * 65536 + 65535, idx0)
    expansions = 0
    while size > 0:
        state, size = _pop(heap_key, heap_val, size)
        expansions += 1
        if expansions > max_expansions:
            return -1
        c = state % num_cells
        rest = state // num_cells
        seg = rest % 2
        rel = rest // 2
        if rel + 1 >= horizon:
            continue
        tau = t + rel
        tau2 = tau + 1
        s1 = tau % horizon
        s2 = tau2 % horizon
        tgt = tg0 if seg == 0 else tg1
        ld = ld0 if seg == 0 else ld1
        for a in range(5):
            c2 = nbr[c, a]
            if c2 < 0:
                continue
            seg2 = seg
            goal = False
            if a != STAY:
                if not parking and c2 == tgt:
                    if seg + 1 < nseg:
                        seg2 = seg + 1
                    else:
                        goal = True
                elif not passable[ld, c2]:
                    continue
            # vertex conflicts: another plan or a hold occupies c2 at tau2
            if res_t[b, s2, c2] == tau2 and res_a[b, s2, c2] != agent:
                continue
            if hold_from[b, c2] <= tau2 and hold_by[b, c2] != agent:
                continue
            # swap conflicts: the agent in c2 at tau comes to c at tau2
            if a != STAY and res_t[b, s1, c2] == tau:
                other = res_a[b, s1, c2]
                if other != agent and res_t[b, s2, c] == tau2 and res_a[b, s2, c] == other:
                    continue
            if ld == 1:
                z2 = zone[c2]
                if z2 >= 0 and z2 != exempt:
                    # rule (b): the zone is ours at tau2, and at tau too when entering it
                    if _zone_taken(
                        zres_t, zres_a, zhold_from, zhold_by, b, z2, agent, tau2, horizon
                    ):
                        continue
                    if zone[c] != z2 and _zone_taken(
                        zres_t, zres_a, zhold_from, zhold_by, b, z2, agent, tau, horizon
                    ):
                        continue
            if parking and park_goal[c2] and a != STAY:
                last = _free_after(res_t, res_a, hold_from, hold_by, b, c2, agent, t, horizon)
                goal = last < tau2
                if not goal:
                    continue
            if goal:
                if not parking and tau2 <= last_goal:
                    continue  # someone passes the goal later: arriving now would block them
                if end_zone >= 0 and tau2 <= last_zone:
                    continue  # another loaded plan visits the goal's zone later
                # reconstruct: c2 <- c <- parents
                length = rel + 2
                path_out[rel + 1] = c2
                node = state
                k = rel
                while node >= 0:
                    path_out[k] = node % num_cells
                    node = parent[node]
                    k -= 1
                return length
            if parking:
                h = 0
            else:
                ld2 = ld0 if seg2 == 0 else ld1
                tgt2 = tg0 if seg2 == 0 else tg1
                h = dist[ld2, tindex[tgt2], c2]
                if seg2 == 0 and nseg == 2:
                    h += between
            if h >= INF or rel + 1 + h >= horizon:
                continue
            idx = ((rel + 1) * 2 + seg2) * num_cells + c2
            if seen[idx] == stamp:
                continue
            seen[idx] = stamp
            parent[idx] = state
            # f first, then deeper (later) states first among equal f
            key = np.int64(rel + 1 + h) * 65536 + (65535 - (rel + 1))
            size = _push(heap_key, heap_val, size, key, idx)
    return -1


@numba.njit(cache=True)
def _reset_env(
    b, t, pos, loaded, zone, res_t, hold_from, hold_by, zres_t, zhold_from, zhold_by,
    p_len, hold_cell, retired,
):  # fmt: skip
    res_t[b] = -1
    hold_from[b] = INF
    zres_t[b] = -1
    zhold_from[b] = INF
    p_len[b] = 0
    if t == 0:
        retired[b] = False
    for j in range(pos.shape[1]):
        hold_from[b, pos[b, j]] = t
        hold_by[b, pos[b, j]] = j
        hold_cell[b, j] = pos[b, j]
        z = zone[pos[b, j]]
        if loaded[b, j] and z >= 0 and zhold_from[b, z] >= INF:
            zhold_from[b, z] = t
            zhold_by[b, z] = j


@numba.njit(cache=True, inline="always")
def _mark_zone(zres_t, zres_a, b, z, tau, agent, horizon):
    s = tau % horizon
    zres_t[b, s, z] = tau
    zres_a[b, s, z] = agent


@numba.njit(cache=True)
def tp_step(
    pos, target, loaded, phase, steps,
    nbr, passable, tindex, dist, safe_park, zone,
    res_t, res_a, hold_from, hold_by, zres_t, zres_a, zhold_from, zhold_by,
    paths, p_t0, p_len, hold_cell, pod_of, prev_phase, prev_target, last_t, retired,
    seen, parent, stamp, heap_key, heap_val, max_expansions, action, stats,
):  # fmt: skip
    """One planning step for every env of the batch; writes ``action`` ``[N, A]``.

    ``zone`` (int32 ``[C]``) holds the dead-end zone of each cell, -1 outside (all -1: no zone
    rule); ``zres_t`` / ``zres_a`` (``[N, horizon, Z]``) and ``zhold_from`` / ``zhold_by``
    (``[N, Z]``) are the zone reservations, like ``res_*`` / ``hold_*`` for cells.
    """
    n, num_agents = pos.shape
    horizon = res_t.shape[1]
    num_cells = nbr.shape[0]
    no_park = np.zeros(0, np.bool_)
    park_goal = np.zeros(num_cells, np.bool_)
    for b in range(n):
        t = steps[b]
        # tasks seen since the last call: the pod a delivering AGV must return to, served pods
        for j in range(num_agents):
            ph = phase[b, j]
            if ph == PHASE_TO_STATION:
                if prev_phase[b, j] == PHASE_TO_POD and last_t[b] == t - 1:
                    pod_of[b, j] = prev_target[b, j]
            elif ph == PHASE_IDLE:
                pod_of[b, j] = -1
            else:
                pod_of[b, j] = target[b, j]
            if prev_phase[b, j] == PHASE_RETURN and ph != PHASE_RETURN and last_t[b] == t - 1:
                retired[b, prev_target[b, j]] = True
        # a new job, a skipped step or an AGV that did not follow its plan: plan from scratch
        fresh = t == 0 or last_t[b] != t - 1
        if not fresh:
            for j in range(num_agents):
                if p_len[b, j] > 0:
                    k = min(t - p_t0[b, j], p_len[b, j] - 1)
                    if paths[b, j, k] != pos[b, j]:
                        fresh = True
                        break
                elif hold_cell[b, j] != pos[b, j]:
                    fresh = True
                    break
        if fresh:
            _reset_env(
                b, t, pos, loaded, zone, res_t, hold_from, hold_by, zres_t, zhold_from,
                zhold_by, p_len, hold_cell, retired,
            )  # fmt: skip
            stats[1] += 1
        for j in range(num_agents):
            # a plan that has ended becomes a hold of its end cell (already recorded)
            if p_len[b, j] > 0 and t >= p_t0[b, j] + p_len[b, j] - 1:
                p_len[b, j] = 0
                hold_cell[b, j] = pos[b, j]
        for j in range(num_agents):
            if p_len[b, j] > 0:
                continue
            here = pos[b, j]
            ph = phase[b, j]
            ld = 1 if loaded[b, j] else 0
            nseg, tg0, tg1, ld0, ld1 = 1, target[b, j], -1, ld, ld
            goal_mask = no_park
            if ph == PHASE_IDLE:
                # parking rule: stay on a served pod spot that cuts no route, else drive to one
                if safe_park[here] and retired[b, here]:
                    continue
                any_goal = False
                for c in range(num_cells):
                    park_goal[c] = safe_park[c] and retired[b, c] and hold_from[b, c] >= INF
                    any_goal = any_goal or park_goal[c]
                if not any_goal:
                    continue
                goal_mask = park_goal
                ld0 = ld1 = 0
            elif ph == PHASE_TO_STATION and pod_of[b, j] >= 0:
                nseg, tg1 = 2, pod_of[b, j]
            if hold_cell[b, j] >= 0 and hold_by[b, here] == j:
                hold_from[b, here] = INF
            zh = zone[here]
            if zh >= 0 and zhold_by[b, zh] == j:
                zhold_from[b, zh] = INF
            stamp[0] += 1
            stats[0] += 1
            length = _search(
                b, j, here, t, nseg, tg0, tg1, ld0, ld1, goal_mask,
                nbr, passable, tindex, dist, res_t, res_a, hold_from, hold_by,
                zone, zres_t, zres_a, zhold_from, zhold_by,
                seen, parent, stamp[0], heap_key, heap_val, max_expansions, paths[b, j],
            )  # fmt: skip
            if length < 0:
                # no path yet: keep holding this cell (others avoid it), retry next step
                hold_from[b, here] = t
                hold_by[b, here] = j
                hold_cell[b, j] = here
                if ld0 == 1 and zh >= 0 and (zhold_from[b, zh] >= INF or zhold_by[b, zh] == j):
                    zhold_from[b, zh] = t
                    zhold_by[b, zh] = j
                stats[2] += 1
                continue
            for k in range(length):
                tau = t + k
                s = tau % horizon
                cell = paths[b, j, k]
                res_t[b, s, cell] = tau
                res_a[b, s, cell] = j
                z = zone[cell]
                if ld0 == 1 and z >= 0:
                    # loaded plans: ld0 == ld1 (deliver + return), so one flag covers the path
                    _mark_zone(zres_t, zres_a, b, z, tau, j, horizon)
                    if k > 0 and zone[paths[b, j, k - 1]] != z:
                        _mark_zone(zres_t, zres_a, b, z, tau - 1, j, horizon)
            end = paths[b, j, length - 1]
            hold_from[b, end] = t + length - 1
            hold_by[b, end] = j
            if ld0 == 1 and zone[end] >= 0:
                zhold_from[b, zone[end]] = t + length - 1
                zhold_by[b, zone[end]] = j
            hold_cell[b, j] = -1
            p_t0[b, j] = t
            p_len[b, j] = length
        for j in range(num_agents):
            act = STAY
            if p_len[b, j] > 0:
                k = t - p_t0[b, j]
                if k + 1 < p_len[b, j]:
                    nxt = paths[b, j, k + 1]
                    for a in range(4):
                        if nbr[pos[b, j], a] == nxt:
                            act = a
            action[b, j] = act
            prev_phase[b, j] = phase[b, j]
            prev_target[b, j] = target[b, j]
        last_t[b] = t
