"""Every metric of :func:`evaluate_policy` pinned on small jobs: the same seed and policy give the
same numbers as the reference loop (values recorded from it), whatever the loop's bookkeeping."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.modules.pibt import PIBTPolicy
from sdqn_torchrl.transforms import SafetyFilter

NAN = math.nan


class RandomActions(TensorDictModuleBase):
    """Uniform actions from the module's own generator: collides, and makes filters fire."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [("agents", "position")], [("agents", "action")]
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.get(("agents", "position")).shape[:-1]
        action = torch.randint(0, 5, shape, generator=self.generator)
        return tensordict.set(("agents", "action"), action)


def _case(name: str):
    """(env, policy, evaluate_policy keywords) of each pinned job set."""
    if name == "cycles":  # deterministic greedy policy: within-leg cycle detection stops it
        env = RMFSEnv("paper", num_agvs=4, batch_size=[3], seed=0, max_steps=600)
        return env, ShortestPathPolicy(env.layout, detour_prob=0.0), {"seed": 3}
    if name == "stall":  # stall_steps without a goal
        env = RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0, max_steps=500)
        policy = ShortestPathPolicy(env.layout, seed=1)
        return env, policy, {"seed": 5, "detect_cycles": False, "stall_steps": 40}
    if name == "stay_filter_cap":  # max_agent_actions
        env = TransformedEnv(
            RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0, max_steps=300), SafetyFilter()
        )
        policy = ShortestPathPolicy(env.base_env.layout, seed=2)
        return env, policy, {"seed": 1, "detect_cycles": False, "max_agent_actions": 1500}
    if name == "random_stay_filter":  # overrides of the stop filter
        env = TransformedEnv(
            RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0, max_steps=300), SafetyFilter()
        )
        return env, RandomActions(seed=2), {"seed": 1, "detect_cycles": False, "max_steps": 120}
    if name == "random_collisions":
        env = RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0, max_steps=300)
        return env, RandomActions(seed=3), {"seed": 2, "detect_cycles": False, "max_steps": 120}
    if name == "pibt_shield":  # finished jobs behind the stateful shield, with overrides
        env = TransformedEnv(
            RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0, max_steps=3000),
            SafetyFilter(fallback="pibt"),
        )
        return env, ShortestPathPolicy(env.base_env.layout, detour_prob=0.0), {"seed": 7}
    if name == "pibt_truncated":  # the env's own truncation ends the jobs
        env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0, max_steps=250)
        return env, PIBTPolicy(env.layout), {"seed": 11, "max_steps": 400}
    if name == "pibt_finished":
        env = RMFSEnv("paper", num_agvs=8, batch_size=[2], seed=0, max_steps=2000)
        return env, PIBTPolicy(env.layout), {"seed": 4}
    raise KeyError(name)


PINNED = {
    "cycles": {
        "completion_degree": [0.07000000029802322, 0.0, 0.0],
        "finished": [False, False, False],
        "action_length": [NAN, NAN, NAN],
        "makespan": [NAN, NAN, NAN],
        "collisions": [0, 0, 0],
        "safety_overrides": [0, 0, 0],
        "stuck": [True, True, True],
        "steps": [178, 26, 33],
        "legs_completed": [26, 5, 5],
        "moves": [NAN, NAN, NAN],
        "agent_actions": [712, 104, 132],
        "capped": [False, False, False],
    },
    "stall": {
        "completion_degree": [0.019999999552965164, 0.4699999988079071],
        "finished": [False, False],
        "action_length": [NAN, NAN],
        "makespan": [NAN, NAN],
        "collisions": [0, 0],
        "safety_overrides": [0, 0],
        "stuck": [True, False],
        "steps": [100, 500],
        "legs_completed": [12, 146],
        "moves": [NAN, NAN],
        "agent_actions": [400, 2000],
        "capped": [False, False],
    },
    "stay_filter_cap": {
        "completion_degree": [0.03999999910593033, 0.019999999552965164],
        "finished": [False, False],
        "action_length": [NAN, NAN],
        "makespan": [NAN, NAN],
        "collisions": [0, 0],
        "safety_overrides": [0, 0],
        "stuck": [False, False],
        "steps": [188, 188],
        "legs_completed": [19, 16],
        "moves": [NAN, NAN],
        "agent_actions": [1504, 1504],
        "capped": [True, True],
    },
    "random_stay_filter": {
        "completion_degree": [0.0, 0.0],
        "finished": [False, False],
        "action_length": [NAN, NAN],
        "makespan": [NAN, NAN],
        "collisions": [0, 0],
        "safety_overrides": [141, 107],
        "stuck": [False, False],
        "steps": [120, 120],
        "legs_completed": [1, 0],
        "moves": [NAN, NAN],
        "agent_actions": [960, 960],
        "capped": [False, False],
    },
    "random_collisions": {
        "completion_degree": [0.0, 0.0],
        "finished": [False, False],
        "action_length": [NAN, NAN],
        "makespan": [NAN, NAN],
        "collisions": [179, 133],
        "safety_overrides": [0, 0],
        "stuck": [False, False],
        "steps": [120, 120],
        "legs_completed": [5, 0],
        "moves": [NAN, NAN],
        "agent_actions": [960, 960],
        "capped": [False, False],
    },
    "pibt_shield": {
        "completion_degree": [1.0, 1.0],
        "finished": [True, True],
        "action_length": [4766.0, 4875.0],
        "makespan": [1220.0, 1255.0],
        "collisions": [0, 0],
        "safety_overrides": [348, 293],
        "stuck": [False, False],
        "steps": [1220, 1255],
        "legs_completed": [300, 300],
        "moves": [3631.0, 3690.0],
        "agent_actions": [4766, 4875],
        "capped": [False, False],
    },
    "pibt_truncated": {
        "completion_degree": [0.11999999731779099, 0.10999999940395355, 0.12999999523162842],
        "finished": [False, False, False],
        "action_length": [NAN, NAN, NAN],
        "makespan": [NAN, NAN, NAN],
        "collisions": [0, 0, 0],
        "safety_overrides": [0, 0, 0],
        "stuck": [False, False, False],
        "steps": [250, 250, 250],
        "legs_completed": [38, 35, 43],
        "moves": [NAN, NAN, NAN],
        "agent_actions": [500, 500, 500],
        "capped": [False, False, False],
    },
    "pibt_finished": {
        "completion_degree": [1.0, 1.0],
        "finished": [True, True],
        "action_length": [3938.0, 4291.0],
        "makespan": [516.0, 558.0],
        "collisions": [0, 0],
        "safety_overrides": [0, 0],
        "stuck": [False, False],
        "steps": [516, 558],
        "legs_completed": [300, 300],
        "moves": [3773.0, 4055.0],
        "agent_actions": [3938, 4291],
        "capped": [False, False],
    },
}


def _same(got: list, want: list) -> bool:
    return len(got) == len(want) and all(
        (math.isnan(g) and math.isnan(w)) if isinstance(w, float) and math.isnan(w) else g == w
        for g, w in zip(got, want)
    )


@pytest.mark.parametrize("name", list(PINNED))
def test_metrics_match_the_reference_loop(name):
    env, policy, kwargs = _case(name)
    metrics = evaluate_policy(env, policy, threads=1, **kwargs).to_dict()
    for key, want in PINNED[name].items():
        assert _same(metrics[key], want), (key, metrics[key], want)
