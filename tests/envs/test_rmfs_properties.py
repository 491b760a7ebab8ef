"""Property tests of the simulator's invariants over random layouts, actions and seeds."""

from __future__ import annotations

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import step_mdp

from sdqn_torchrl.envs import PHASE_IDLE, PHASE_RETURN, POD, LayoutError, RMFSEnv, WarehouseLayout


@st.composite
def layouts(draw):
    """Random small warehouses: pods in 1x2 blocks between aisles, a station on the edge."""
    blocks_r = draw(st.integers(1, 3))
    blocks_c = draw(st.integers(1, 3))
    height, width = 3 * blocks_r + 1, 3 * blocks_c + 1
    rows = [["." if r % 3 == 0 or c % 3 == 0 else "P" for c in range(width)] for r in range(height)]
    for r in range(height):  # randomly turn some pod cells into aisles
        for c in range(width):
            if rows[r][c] == "P" and draw(st.booleans()) and draw(st.booleans()):
                rows[r][c] = "."
    station_cols = draw(st.lists(st.integers(0, width - 1), min_size=1, max_size=3, unique=True))
    for c in station_cols:
        rows[height - 1][c] = "S"
    free = [(0, c) for c in range(width) if rows[0][c] == "."]
    for r, c in free[: draw(st.integers(1, min(4, len(free))))]:
        rows[r][c] = "@"
    return "\n".join("".join(r) for r in rows)


def _valid_layout(text):
    try:
        # as the env validates it (random station assignment: every pod to every station)
        return WarehouseLayout.from_ascii(text).validate(station_assignment="random")
    except LayoutError:
        return None


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=layouts(), seed=st.integers(0, 2**16), data=st.data())
def test_invariants_under_random_actions(text, seed, data):
    layout = _valid_layout(text)
    if layout is None:
        return
    num_agvs = data.draw(st.integers(1, len(layout.start_cells)))
    env = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[4], seed=seed, max_steps=10_000)
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    pod_spot = layout.grid == POD
    total = layout.num_pods
    returned_count = torch.zeros(4, dtype=torch.int64)
    for _ in range(60):
        td["agents", "action"] = torch.randint(5, (4, num_agvs), generator=gen)
        prev = td["agents", "position"].clone()
        td = env.step(td)
        nxt = td["next"]
        pos = nxt["agents", "position"]
        h, w = layout.shape
        # in bounds
        assert (pos[..., 0] >= 0).all() and (pos[..., 0] < h).all()
        assert (pos[..., 1] >= 0).all() and (pos[..., 1] < w).all()
        # never two AGVs in one cell
        cells = pos[..., 0] * w + pos[..., 1]
        assert all(len(set(row.tolist())) == num_agvs for row in cells)
        # never swap
        if num_agvs > 1:
            swap = (pos.unsqueeze(2) == prev.unsqueeze(1)).all(-1) & (
                prev.unsqueeze(2) == pos.unsqueeze(1)
            ).all(-1)
            moved = (pos != prev).any(-1)
            swap &= moved.unsqueeze(2) & moved.unsqueeze(1)
            assert not swap.any()
        # moves are single steps
        assert ((pos - prev).abs().sum(-1) <= 1).all()
        # a loaded AGV is never on a foreign pod spot (only its target, or the spot it lifted from)
        loaded = nxt["agents", "loaded"].squeeze(-1)
        on_spot = pod_spot[pos[..., 0], pos[..., 1]]
        target = nxt["agents", "target"]
        at_target = (pos == target).all(-1)
        # entering a spot loaded is only allowed as the target (on arrival the pod is lifted and
        # the target moves on to a station, hence the goal_reached exemption); an AGV that has
        # just lifted its pod may stay on that spot
        arrived = nxt["agents", "goal_reached"].squeeze(-1)
        moved = (pos != prev).any(-1)
        assert not (loaded & on_spot & ~at_target & ~arrived & moved).any()
        # pods are conserved
        assert torch.equal(nxt["pod_map"].sum((-1, -2)) + loaded.sum(-1), torch.full((4,), total))
        # pods are returned at most once: the counter never exceeds the pods, and increases by
        # exactly the number of AGVs that finished a return leg
        drops = nxt["agents", "goal_reached"].squeeze(-1) & (
            td["agents", "phase"].squeeze(-1) == PHASE_RETURN
        )
        returned_count += drops.sum(-1)
        assert torch.equal(nxt["pods_returned"].squeeze(-1), returned_count)
        assert (returned_count <= total).all()
        td = step_mdp(td)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_metrics_match_a_direct_count(seed):
    from sdqn_torchrl.evaluation import evaluate_policy
    from sdqn_torchrl.modules import ShortestPathPolicy

    layout = WarehouseLayout.from_ascii("@.@..\n.PP.P\n.....\n..S.S\n")
    env = RMFSEnv(layout, num_agvs=2, batch_size=[3], seed=seed, max_steps=400)
    metrics = evaluate_policy(env, ShortestPathPolicy(layout, seed=seed), detect_cycles=False)
    # replay the same jobs by hand
    env2 = RMFSEnv(layout, num_agvs=2, batch_size=[3], seed=seed, max_steps=400)
    policy = ShortestPathPolicy(layout, seed=seed)
    td = env2.reset()
    busy_steps = torch.zeros(3, dtype=torch.int64)
    collisions = torch.zeros(3, dtype=torch.int64)
    finished_at = torch.full((3,), -1)
    legs = torch.zeros(3, dtype=torch.int64)
    for t in range(400):
        active = finished_at < 0
        busy_steps += torch.where(
            active, (td["agents", "phase"].squeeze(-1) != PHASE_IDLE).sum(-1), 0
        )
        td = env2.step(policy(td))
        collisions += torch.where(active, td["next", "agents", "collision"].sum((-1, -2)), 0)
        legs += torch.where(active, td["next", "agents", "goal_reached"].sum((-1, -2)), 0)
        done_now = active & (td["next", "pods_returned"].squeeze(-1) == layout.num_pods)
        finished_at = torch.where(done_now, t + 1, finished_at)
        if (finished_at >= 0).all():
            break
        td = step_mdp(td)
    for i in range(3):
        if finished_at[i] >= 0:
            assert metrics.finished[i]
            assert metrics.makespan[i] == finished_at[i]
            assert metrics.action_length[i] == busy_steps[i]
        assert metrics.collisions[i] == collisions[i]
        assert metrics.legs_completed[i] == legs[i]
        # three legs per returned pod, plus the current pod's legs done so far
        returned = round(metrics.completion_degree[i] * layout.num_pods)
        assert 3 * returned <= legs[i] <= 3 * returned + 2 * env.num_agvs
