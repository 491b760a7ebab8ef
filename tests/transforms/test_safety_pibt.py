"""SafetyFilter(fallback="pibt"): the CS-PIBT shield behind a policy's action values."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from sdqn_torchrl._moves import resolve_conflicts
from sdqn_torchrl.envs import PHASE_IDLE, RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.pibt import PIBTPolicy
from sdqn_torchrl.modules.token_passing import TokenPassingPolicy
from sdqn_torchrl.transforms import SafetyFilter

_DELTAS = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])

_UNREACHABLE = 1 << 30


class DistanceValues(torch.nn.Module):
    """Action values = minus the distance-to-go after each move (the planner's own order)."""

    def __init__(self, layout):
        super().__init__()
        self.width = layout.shape[1]
        height, width = layout.shape
        self.fields = torch.stack(
            [layout.distance_fields(loaded=f).flatten(1) for f in (False, True)]
        )
        self.deltas = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])
        self.shape = (height, width)

    def forward(self, td):
        pos, target = td["agents", "position"], td["agents", "target"]
        loaded = td["agents", "loaded"].squeeze(-1).long()
        nxt = pos.unsqueeze(-2) + self.deltas
        height, width = self.shape
        nxt_r, nxt_c = nxt[..., 0].clamp(0, height - 1), nxt[..., 1].clamp(0, width - 1)
        t = (target[..., 0] * width + target[..., 1]).unsqueeze(-1).expand_as(nxt_r)
        dist = self.fields[loaded.unsqueeze(-1).expand_as(nxt_r), t, nxt_r * width + nxt_c]
        values = -dist.float()
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


class RandomValues(torch.nn.Module):
    def __init__(self, seed):
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        values = torch.rand(td["agents", "position"].shape[:-1] + (5,), generator=self.gen)
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


@pytest.mark.parametrize("preference", ["values", "distance_first"])
def test_distance_preferences_reproduce_pibt_policy_exactly(preference):
    # the replan mode is CS-PIBT: with distance preferences it is PIBT itself; distance first,
    # equal values on equal distances leave PIBT's own random tie-breaks: PIBT again
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[4], seed=0),
        SafetyFilter(
            fallback="pibt",
            pibt_mode="replan",
            pibt_preference=preference,
            pibt_stall_fallback=None,
            pibt_seed=5,
            executed_action_key=("agents", "executed"),
        ),
    )
    values = DistanceValues(env.base_env.layout)
    planner = PIBTPolicy(env.base_env.layout, seed=5)
    td = env.reset()
    for _ in range(150):
        td = values(td)
        expected = planner(td.clone())["agents", "action"]
        td = env.step(td)
        assert torch.equal(td["next", "agents", "executed"], expected)
        assert not bool(td["next", "agents", "collision"].any())
        td = td["next"]


@pytest.mark.parametrize(
    "shield",
    [
        {},  # minimal intervention with the stall fallback (the default)
        {"pibt_mode": "replan", "pibt_age_fallback": 25, "pibt_stall_fallback": None},
    ],
    ids=["minimal", "replan_age"],
)
def test_random_preferences_finish_fresh_8_agv_jobs(shield):
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[3], seed=0, max_steps=12000),
        SafetyFilter(fallback="pibt", pibt_seed=0, **shield),
    )
    metrics = evaluate_policy(env, RandomValues(0), seed=123, detect_cycles=False)
    assert all(metrics.finished), metrics.summary()
    assert sum(metrics.collisions) == 0
    # the shield overrode the random network often (it is random), and counted it
    assert min(metrics.safety_overrides) > 0


def test_shield_never_strands_and_flags_exactly_the_changed_next_cells():
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[16], seed=2),
        SafetyFilter(fallback="pibt"),
    )
    layout = env.base_env.layout
    width = layout.shape[1]
    fields = torch.stack([layout.distance_fields(loaded=f).flatten(1) for f in (False, True)])
    policy = RandomValues(1)
    td = env.reset()
    for _ in range(150):
        td = policy(td)
        pos, target = td["agents", "position"], td["agents", "target"]
        loaded = td["agents", "loaded"].squeeze(-1)
        # the top legal preference: the env's static rules (occupancy left to the conflict
        # rule) and no stranding
        static_ok = env.base_env._move_ok.view(16, 8, 5).clone()
        nb = pos.unsqueeze(-2) + _DELTAS
        inside = ((nb >= 0) & (nb < width)).all(-1)
        flat_nb = nb[..., 0].clamp(0, width - 1) * width + nb[..., 1].clamp(0, width - 1)
        t = (target[..., 0] * width + target[..., 1]).unsqueeze(-1).expand_as(flat_nb)
        strands = loaded.unsqueeze(-1) & (fields[1][t, flat_nb] >= _UNREACHABLE)
        legal = static_ok & inside & ~strands
        legal[..., 4] = True
        proposal = torch.where(legal, td["agents", "action_value"], -1.0).argmax(-1)
        desired = pos + _DELTAS[proposal]
        env_next = torch.where(
            resolve_conflicts(pos, desired, proposal != 4).unsqueeze(-1), desired, pos
        )
        td = env.step(td)
        nxt = td["next"]
        assert not bool(nxt["agents", "collision"].any())
        npos, ntarget = nxt["agents", "position"], nxt["agents", "target"]
        nloaded = nxt["agents", "loaded"].squeeze(-1).long()
        dist = fields[
            nloaded, ntarget[..., 0] * width + ntarget[..., 1], npos[..., 0] * width + npos[..., 1]
        ]
        assert bool((dist < _UNREACHABLE).all())
        # an override flag is exactly "the next cell is neither the asked-for one nor the one
        # the env would have given the proposal", for busy agents
        busy = td["agents", "phase"].squeeze(-1) != PHASE_IDLE
        changed = (npos != desired).any(-1) & (npos != env_next).any(-1)
        flag = nxt["agents", "safety_override"].squeeze(-1)
        assert torch.equal(flag, changed & busy)
        td = nxt


def test_pibt_fallback_without_values_follows_the_chosen_action_and_stop_stays_default():
    assert SafetyFilter().fallback == "stay"
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0),
        SafetyFilter(fallback="pibt", executed_action_key=("agents", "executed")),
    )
    td = env.reset()
    td["agents", "action"] = torch.full((2, 4), 4)  # everybody stays: a free choice is kept
    td = env.step(td)
    assert (td["next", "agents", "executed"] == 4).all()
    with pytest.raises(ValueError, match="pibt_age_fallback"):
        SafetyFilter(fallback="pibt", pibt_age_fallback=-1)
    with pytest.raises(ValueError, match="pibt_stall_fallback"):
        SafetyFilter(fallback="pibt", pibt_stall_fallback=-1)
    with pytest.raises(ValueError, match="pibt_mode"):
        SafetyFilter(fallback="pibt", pibt_mode="always")
    with pytest.raises(ValueError, match="pibt_strict_zones"):
        SafetyFilter(fallback="pibt", pibt_strict_zones="sometimes")
    with pytest.raises(ValueError, match="unknown pibt_keys"):
        SafetyFilter(fallback="pibt", pibt_keys={"tgt": "x"})


def test_eval_config_builds_the_shield():
    from sdqn_torchrl.config import TrainConfig
    from sdqn_torchrl.training.env_factory import make_eval_env

    cfg = TrainConfig()
    cfg.env.num_agvs, cfg.eval.jobs = 4, 2
    cfg.eval.safety_filter, cfg.eval.safety_fallback, cfg.eval.pibt_age_fallback = True, "pibt", 25
    env = make_eval_env(cfg)
    shield = [t for t in env.transform if isinstance(t, SafetyFilter)][0]
    assert shield.fallback == "pibt" and shield.pibt_age_fallback == 25
    td = env.rollout(20, RandomValues(0), break_when_any_done=False)
    assert not bool(td["next", "agents", "collision"].any())


# ---------------------------------------------------------------- minimal intervention


def _one_step(agents: dict, values: list[list[float]], **shield) -> tuple[TensorDict, SafetyFilter]:
    """The shield's inverse call on one hand-made ``paper`` state (batch of one env)."""
    layout = WarehouseLayout.load("paper")
    f = SafetyFilter(fallback="pibt", layout=layout, **shield)
    n = len(agents["position"])
    td = TensorDict(
        {
            "agents": {
                "position": torch.tensor([agents["position"]]),
                "target": torch.tensor([agents["target"]]),
                "loaded": torch.tensor([agents["loaded"]]).view(1, n, 1),
                "phase": torch.tensor([agents["phase"]]).view(1, n, 1),
                "goal_reached": torch.zeros(1, n, 1, dtype=torch.bool),
                "action_value": torch.tensor([values]),
                "action": torch.tensor([values]).argmax(-1),
            },
            "job_steps": torch.zeros(1, 1, dtype=torch.int64),
        },
        batch_size=[1],
    )
    return f._inv_call(td), f


def _ends(td: TensorDict) -> torch.Tensor:
    pos = td["agents", "position"][0]
    return pos + _DELTAS[td["agents", "action"][0]]


def _env_rule_moves_all(td: TensorDict) -> bool:
    """The executed joint action collides nowhere under the env's own conflict rule."""
    pos, action = td["agents", "position"], td["agents", "action"]
    moving = action != 4
    return bool(torch.equal(resolve_conflicts(pos, pos + _DELTAS[action], moving), moving))


def test_pibt_own_actions_behind_the_shield_are_pibt_with_zero_overrides():
    shielded = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0), SafetyFilter(fallback="pibt")
    )
    alone = RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0)
    shielded.set_seed(7)
    alone.set_seed(7)
    teacher = PIBTPolicy(alone.layout, seed=0)
    reference = PIBTPolicy(alone.layout, seed=0)
    td, ref = shielded.reset(), alone.reset()
    for _ in range(300):
        td = teacher(td)
        # the teacher's action as the top preference (then distance-to-go)
        td["agents", "action_value"] = torch.nn.functional.one_hot(td["agents", "action"], 5)
        td = shielded.step(td)
        ref = alone.step(reference(ref))
        assert torch.equal(td["next", "agents", "position"], ref["next", "agents", "position"])
        assert not bool(td["next", "agents", "safety_override"].any())
        td, ref = step_mdp(td, exclude_action=True), step_mdp(ref, exclude_action=True)
    assert int(td["safety_overrides"].sum()) == 0


def test_collision_free_proposal_is_executed_unchanged():
    # token passing's plans are collision-free; with rule (b) left to PIBT's own moves the
    # shield must not touch them
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0),
        SafetyFilter(
            fallback="pibt", pibt_strict_zones=False, executed_action_key=("agents", "executed")
        ),
    )
    teacher = TokenPassingPolicy(env.base_env.layout)
    td = env.reset()
    for _ in range(200):
        td = env.step(teacher(td))
        assert torch.equal(td["next", "agents", "executed"], td["agents", "action"])
        assert not bool(td["next", "agents", "safety_override"].any())
        td = step_mdp(td, exclude_action=True)
    # a hand-made safe joint move, with a follower into a vacated cell: unchanged, not planned
    agents = {
        "position": [[0, 5], [0, 4], [6, 0]],
        "target": [[1, 7], [1, 7], [1, 1]],
        "loaded": [False, False, False],
        "phase": [0, 0, 0],
    }
    values = [[0, 1, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0]]  # right, right, down
    out, f = _one_step(agents, values)
    assert out["agents", "action"].tolist() == [[1, 1, 2]]
    assert not bool(f._planner.last_planned.any())
    assert not bool(out["agents", "safety_override"].any())


def test_conflicting_proposal_is_resolved_and_unaffected_agents_are_kept():
    agents = {
        "position": [[0, 5], [0, 7], [6, 0]],
        "target": [[1, 7], [1, 4], [1, 1]],
        "loaded": [False, False, False],
        "phase": [0, 0, 0],
    }
    values = [[0, 1, 0, 0, 0], [0, 0, 0, 1, 0], [0, 0, 1, 0, 0]]  # both into (0, 6); down
    out, f = _one_step(agents, values)
    ends = _ends(out)
    assert len({tuple(e) for e in ends.tolist()}) == 3
    assert _env_rule_moves_all(out)
    assert bool(f._planner.last_planned.all())
    assert (ends[:2] == torch.tensor([0, 6])).all(-1).sum() == 1  # exactly one gets the cell
    assert out["agents", "action"][0, 2] == 2  # the unaffected agent keeps its move


def test_blocked_move_versus_stay_is_not_an_override():
    # agent 0 asks to enter the cell of agent 1, which stays: the env would block it, the
    # shield makes it stay (its next preference): same next cell, no override
    agents = {
        "position": [[0, 5], [0, 6]],
        "target": [[1, 7], [1, 4]],
        "loaded": [False, False],
        "phase": [0, 0],
    }
    out, _ = _one_step(agents, [[0, 1.0, 0, 0, 0.9], [0, 0, 0, 0, 1.0]])
    assert out["agents", "action"].tolist() == [[4, 4]]
    assert not bool(out["agents", "safety_override"].any())
    # its next preference is a move down instead: that changes where it goes
    out, _ = _one_step(agents, [[0, 1.0, 0.9, 0, 0], [0, 0, 0, 0, 1.0]])
    assert out["agents", "action"].tolist() == [[2, 4]]
    assert out["agents", "safety_override"].view(-1).tolist() == [True, False]


@pytest.mark.parametrize("strict", [True, False])
def test_dead_end_zone_rule_is_enforced_on_a_collision_free_proposal(strict):
    # loaded agent 0 is inside the station zone of (15, 3); loaded agent 1 proposes to enter it
    # from (12, 3): no collision, but rule (b) forbids a second loaded AGV in the zone
    agents = {
        "position": [[14, 0], [12, 3]],
        "target": [[15, 3], [15, 3]],
        "loaded": [True, True],
        "phase": [1, 1],
    }
    out, f = _one_step(agents, [[0, 0, 1, 0, 0], [0, 0, 1, 0, 0]], pibt_strict_zones=strict)
    assert out["agents", "action"][0, 0] == 2  # the agent inside keeps its move
    entered = bool(out["agents", "action"][0, 1] == 2)
    assert entered != strict
    assert _env_rule_moves_all(out)


def test_stranding_move_is_never_the_proposal():
    # a loaded AGV at station (15, 9) prefers the pocket (15, 10): its pod spot (1, 1) would be
    # unreachable from there
    agents = {"position": [[15, 9]], "target": [[1, 1]], "loaded": [True], "phase": [2]}
    out, f = _one_step(agents, [[0, 1.0, 0, 0, 0.5]])
    assert f._planner.last_proposal.tolist() == [[4]]  # the next preference: stay
    assert out["agents", "action"].tolist() == [[4]]
    assert not bool(out["agents", "safety_override"].any())  # the top *legal* one was kept


def test_stall_fallback_finishes_a_fleet_that_always_stays():
    # a policy that never moves proposes a collision-free joint action forever: only the stall
    # fallback can finish the job
    layout = WarehouseLayout.grid(2, 2, start_cells=3)
    env = TransformedEnv(
        RMFSEnv(layout, num_agvs=3, batch_size=[2], seed=0, max_steps=3000),
        SafetyFilter(fallback="pibt", pibt_stall_fallback=8),
    )

    class Stay(torch.nn.Module):
        def forward(self, td):
            values = torch.zeros(td["agents", "position"].shape[:-1] + (5,))
            values[..., 4] = 1.0
            td["agents", "action_value"] = values
            td["agents", "action"] = values.argmax(-1)
            return td

    metrics = evaluate_policy(env, Stay(), seed=1, detect_cycles=False)
    assert all(metrics.finished), metrics.summary()
    assert sum(metrics.collisions) == 0


def test_no_detour_into_a_dead_end_finishes_a_jam_of_loaded_agvs():
    # eight loaded AGVs jammed on the aisle above the stations, and a policy whose values rank
    # "down" first: among equally short moves a stalled AGV pushed off the aisle picks the
    # station corridor in front of it, and a loaded AGV in a dead-end zone has top priority, so
    # it would come straight back and push its pusher back (a livelock behind the shield)
    layout = WarehouseLayout.load("paper")
    f = SafetyFilter(fallback="pibt", layout=layout)
    pos = torch.tensor([[[11, 6], [12, 10], [12, 5], [12, 6], [12, 7], [12, 9], [11, 7], [12, 8]]])
    target = torch.tensor(
        [[[15, 6], [15, 3], [15, 6], [15, 3], [10, 5], [15, 3], [15, 9], [15, 6]]]
    )
    loaded = torch.ones(1, 8, 1, dtype=torch.bool)
    phase = torch.ones(1, 8, 1, dtype=torch.int64)
    goal = torch.zeros(1, 8, 1, dtype=torch.bool)
    values = torch.tensor([0.1, 0.2, 1.0, 0.3, 0.0]).expand(1, 8, 5)
    for step in range(200):
        td = TensorDict(
            {
                "agents": {
                    "position": pos,
                    "target": target,
                    "loaded": loaded,
                    "phase": phase,
                    "goal_reached": goal,
                    "action_value": values,
                    "action": values.argmax(-1),
                },
                "job_steps": torch.full((1, 1), step, dtype=torch.int64),
            },
            batch_size=[1],
        )
        out = f._inv_call(td)
        assert _env_rule_moves_all(out)
        tables = f._planner.tables
        wp = tables.width + 2
        nxt = pos + _DELTAS[out["agents", "action"]]
        for i in range(8):
            if not loaded[0, i, 0]:
                continue
            c, v = ((p[0, i, 0] + 1) * wp + p[0, i, 1] + 1 for p in (pos, nxt))
            z = tables.zone[v]
            if z >= 0 and z != tables.zone[c]:
                t = tables.target_index[(target[0, i, 0] + 1) * wp + target[0, i, 1] + 1]
                assert tables.distance[1, t, v] < tables.distance[1, t, c], (step, i)
        pos = nxt
        # a delivered AGV is done (unloaded, idle: pushed out of the way when needed)
        goal = ((pos == target).all(-1) & (phase[..., 0] != PHASE_IDLE)).unsqueeze(-1)
        phase = torch.where(goal, PHASE_IDLE, phase)
        loaded = loaded & ~goal
        target = torch.where(phase == PHASE_IDLE, pos, target)
        if bool((phase == PHASE_IDLE).all()):
            break
    assert bool((phase == PHASE_IDLE).all()), f"{int((phase == PHASE_IDLE).sum())}/8 delivered"


# ---------------------------------------------------------------- distance-first preferences


@pytest.mark.parametrize("mode", ["minimal", "replan"])
def test_distance_first_values_only_break_ties_among_shortest_moves(mode):
    # one AGV (no conflicts): every executed move of the busy AGV is a shortest move, and among
    # the shortest moves it is the one the values rank first, whatever they say about the rest
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=1, batch_size=[6], seed=3),
        SafetyFilter(
            fallback="pibt",
            pibt_mode=mode,
            pibt_preference="distance_first",
            executed_action_key=("agents", "executed"),
        ),
    )
    distances = DistanceValues(env.base_env.layout)
    values = RandomValues(7)
    td = env.reset()
    ties = 0
    for _ in range(120):
        td = values(td)
        dist = -distances(td.clone())["agents", "action_value"]  # distance-to-go after each move
        legal = td["agents", "action_mask"]
        dist = torch.where(legal, dist, torch.full_like(dist, float(_UNREACHABLE)))
        shortest = dist == dist.min(-1, keepdim=True).values
        busy = td["agents", "phase"].squeeze(-1) != PHASE_IDLE
        td = env.step(td)
        executed = td["next", "agents", "executed"]
        ranked = torch.where(shortest, td["agents", "action_value"], torch.tensor(-1.0))
        assert bool(shortest.gather(-1, executed.unsqueeze(-1)).squeeze(-1)[busy].all())
        assert torch.equal(executed[busy], ranked.argmax(-1)[busy])
        ties += int((shortest.sum(-1) > 1)[busy].sum())
        td = step_mdp(td)
    assert ties > 0  # the case the option is for happened


def test_distance_first_bad_values_are_refused():
    from sdqn_torchrl.config import TrainConfig
    from sdqn_torchrl.training.env_factory import pibt_options

    with pytest.raises(ValueError, match="pibt_preference must be one of"):
        SafetyFilter(fallback="pibt", pibt_preference="distance")
    cfg = TrainConfig()
    assert pibt_options(cfg)["pibt_preference"] == "values"
    cfg.eval.pibt_preference = "distance"
    with pytest.raises(ValueError, match="eval.pibt_preference must be one of"):
        pibt_options(cfg)


def test_distance_first_lets_a_frozen_env_follow_the_values():
    # the same state again and again (nobody moved): once an agent has stalled for more than
    # 4 x the stall limit, its env leaves the distance order; a fresh job restores it
    import numpy as np

    from sdqn_torchrl._pibt import PIBTPlanner

    planner = PIBTPlanner(WarehouseLayout.load("paper"), seed=0)
    state = dict(
        position=torch.tensor([[[12, 6], [3, 3]], [[12, 6], [3, 3]]]),
        target=torch.tensor([[[15, 6], [0, 1]], [[15, 6], [0, 1]]]),
        loaded=torch.tensor([[True, False], [True, False]]),
        phase=torch.tensor([[1, 0], [1, 0]]),
        goal_reached=torch.zeros(2, 2, dtype=torch.bool),
    )
    values = torch.rand(2, 2, 5)
    escaped = []
    for step in range(30):
        job_steps = torch.tensor([[0], [0]]) if step == 0 else torch.tensor([[step], [step]])
        if step == 25:
            job_steps[1] = 0  # env 1 starts a new job
        planner(
            **state,
            job_steps=job_steps,
            preference=values,
            stall_fallback=4,
            minimal=True,
            distance_first=True,
        )
        escaped.append(~planner.last_distance_first)
    escaped = torch.from_numpy(np.stack(escaped))
    assert not escaped[:17].any()  # stalled for at most 16 = 4 x 4 steps
    assert escaped[17:25].all()
    assert bool(escaped[25:, 0].all()) and not escaped[25:, 1].any()
