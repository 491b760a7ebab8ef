"""Job accounting of :func:`evaluate_policy`: the paper's action length, makespan, moves, caps."""

from __future__ import annotations

import math
import time

import pytest
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl.envs import PHASE_IDLE, RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import ShortestPathPolicy

# two pods, two AGVs, one station: each AGV serves one pod, the first one done idles
TINY = """
@.@.
.PP.
...S
"""


def _recount(layout, seed: int) -> dict:
    """The accounting recomputed independently from a rollout trace of the same job."""
    env = RMFSEnv(layout, num_agvs=2, seed=seed, max_steps=200)
    env.set_seed(seed)
    trace = env.rollout(200, ShortestPathPolicy(layout, detour_prob=0.0))
    returned = trace["next", "pods_returned"][:, 0]
    makespan = int((returned >= layout.num_pods).nonzero()[0, 0]) + 1
    phase = trace["agents", "phase"][:makespan, :, 0]  # before each step
    moved = (trace["next", "agents", "position"] != trace["agents", "position"]).any(-1)
    # the step at which each AGV finished its last task (became idle)
    idle_from = [
        int((phase[:, a] == PHASE_IDLE).nonzero()[0, 0])
        if (phase[:, a] == PHASE_IDLE).any()
        else makespan
        for a in range(2)
    ]
    return {
        "makespan": makespan,
        "action_length": int((phase != PHASE_IDLE).sum()),
        "moves": int(moved[:makespan].sum()),
        "idle_from": idle_from,
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_two_agv_action_length_sums_busy_agents_not_env_steps(seed):
    layout = WarehouseLayout.from_ascii(TINY)
    env = RMFSEnv(layout, num_agvs=2, batch_size=[1], seed=seed, max_steps=200)
    m = evaluate_policy(env, ShortestPathPolicy(layout, detour_prob=0.0), seed=seed)
    ref = _recount(layout, seed)
    assert m.finished == [True]
    assert m.makespan == [ref["makespan"]]
    assert m.action_length == [ref["action_length"]]
    assert m.moves == [ref["moves"]]
    # each AGV counts until it went idle: the sum of both, which is more than the makespan
    assert ref["action_length"] == sum(ref["idle_from"])
    assert m.makespan[0] < m.action_length[0] < 2 * m.makespan[0]
    assert m.agent_actions == [ref["action_length"]] and m.capped == [False]
    summary = m.summary()
    assert summary["moves"] == ref["moves"] and summary["action_length"] == ref["action_length"]


@pytest.mark.parametrize("num_agvs, cap, steps", [(1, 50, 50), (2, 101, 51), (8, 800, 100)])
def test_agent_action_cap_stops_the_job_at_the_first_step_reaching_it(num_agvs, cap, steps):
    env = RMFSEnv("paper", num_agvs=num_agvs, batch_size=[2], seed=0)
    m = evaluate_policy(
        env, ShortestPathPolicy(env.layout), seed=0, max_agent_actions=cap, detect_cycles=False
    )
    # every AGV has a task early in the job, so each step adds num_agvs busy actions
    assert m.steps == [steps, steps]
    assert m.agent_actions == [steps * num_agvs] * 2
    assert m.capped == [True, True] and m.finished == [False, False]
    assert all(math.isnan(a) for a in m.action_length)  # unfinished: no action length
    assert m.summary()["capped_fraction"] == 1.0


def test_env_step_cap_and_cap_above_the_job_do_not_cap():
    env = RMFSEnv("paper", num_agvs=1, batch_size=[1], seed=0)
    m = evaluate_policy(env, ShortestPathPolicy(env.layout), seed=0, max_steps=30)
    assert m.steps == [30] and m.capped == [False] and m.agent_actions == [30]
    tiny = RMFSEnv(WarehouseLayout.from_ascii(TINY), num_agvs=1, batch_size=[1], seed=0)
    m = evaluate_policy(tiny, ShortestPathPolicy(tiny.layout), seed=0, max_agent_actions=18_000)
    assert m.finished == [True] and m.capped == [False]
    assert m.agent_actions == [int(m.action_length[0])] == [int(m.makespan[0])]


def test_bad_cap_is_a_clear_error():
    env = RMFSEnv("paper", num_agvs=1, seed=0)
    with pytest.raises(ValueError, match="max_agent_actions must be a positive"):
        evaluate_policy(env, ShortestPathPolicy(env.layout), max_agent_actions=0)


def test_eval_config_defaults_to_the_papers_cap():
    from sdqn_torchrl.config import EvalConfig

    assert EvalConfig().max_agent_actions == 18_000


class _Slow(TensorDictModuleBase):
    """A planner that takes at least ``seconds`` per call (a budget miss on every call)."""

    def __init__(self, policy: TensorDictModuleBase, seconds: float) -> None:
        super().__init__()
        self.policy, self.seconds = policy, seconds
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        time.sleep(self.seconds)
        return self.policy(tensordict)


def test_lifelong_rates_follow_legs_pods_and_the_stated_step_length():
    env = RMFSEnv("paper", num_agvs=2, batch_size=[2], seed=0)
    m = evaluate_policy(env, ShortestPathPolicy(env.layout), seed=0, max_steps=120)
    slow = evaluate_policy(
        env, ShortestPathPolicy(env.layout), seed=0, max_steps=120, seconds_per_step=2.0
    )
    for j in range(2):
        assert m.legs_per_step[j] == m.legs_completed[j] / m.steps[j]
        pods = m.completion_degree[j] * env.layout.num_pods
        assert m.pods_per_hour[j] == pytest.approx(pods * 3600 / m.steps[j])
        assert slow.pods_per_hour[j] == pytest.approx(m.pods_per_hour[j] / 2)
    assert m.budget_misses == [0, 0] and m.wait_steps == [0, 0] and m.seconds_per_step == 1.0
    summary = m.summary()
    assert summary["legs_per_step"] == sum(m.legs_per_step) / 2
    assert "budget_misses" not in summary  # no budget: the summary is a function of the jobs
    timing = m.timing()
    assert timing["planner_ms_per_step"] > 0
    assert timing["planner_ms_per_agent"] == pytest.approx(timing["planner_ms_per_step"] / 4)


def test_late_plans_make_every_agv_wait_without_changing_the_trajectory():
    env = RMFSEnv("paper", num_agvs=2, batch_size=[2], seed=0)
    kwargs = {"seed": 0, "max_steps": 20, "detect_cycles": False}
    m = evaluate_policy(env, ShortestPathPolicy(env.layout), **kwargs)
    late = evaluate_policy(
        env, _Slow(ShortestPathPolicy(env.layout), 0.0035), max_planner_ms=1.0, **kwargs
    )
    for key in ("steps", "legs_completed", "agent_actions", "collisions", "completion_degree"):
        assert getattr(late, key) == getattr(m, key), key
    # every call but the first (preprocessing) is late, by at least three budgets
    assert late.budget_misses == [19, 19]
    assert all(w >= 3 * 19 for w in late.wait_steps)
    for j in range(2):
        clock = late.steps[j] + late.wait_steps[j]
        assert late.legs_per_step[j] == late.legs_completed[j] / clock
    summary = late.summary()
    assert summary["budget_misses"] == 19 and late.max_planner_ms == 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"max_planner_ms": 0}, "max_planner_ms must be a positive"),
        ({"seconds_per_step": 0.0}, "seconds_per_step must be positive"),
    ],
)
def test_bad_budget_or_step_length_is_a_clear_error(kwargs, match):
    env = RMFSEnv("paper", num_agvs=1, seed=0)
    with pytest.raises(ValueError, match=match):
        evaluate_policy(env, ShortestPathPolicy(env.layout), **kwargs)
