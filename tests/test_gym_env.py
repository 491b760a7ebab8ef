"""The gymnasium door: our env for gymnasium users, and torchrl's GymEnv over the registered id."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymEnv, GymWrapper
from torchrl.envs.utils import step_mdp

import sdqn_torchrl  # noqa: F401  (registers the id)
from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.gym_env import ENV_ID, RMFSGymEnv
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.transforms import BinaryMapEncoder

SMALL = WarehouseLayout.from_ascii("@.@.@\n.PP.P\n.....\n..S.S\n")


@pytest.mark.parametrize("num_agvs", [1, 8])
@pytest.mark.parametrize("observation", ["planes", "dict"])
def test_check_env_passes_without_warnings(num_agvs, observation):
    env = gymnasium.make(
        ENV_ID, num_agvs=num_agvs, observation=observation, render_mode="rgb_array"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's checker reports soft failures as warnings
        check_env(env.unwrapped)


def test_spaces_follow_the_fleet_size():
    one = gymnasium.make(ENV_ID, num_agvs=1, pod_map=True)
    assert one.action_space == gymnasium.spaces.Discrete(5)
    assert one.observation_space.shape == (6, 16, 16)
    fleet = gymnasium.make(ENV_ID, layout="large", num_agvs=8, num_actions=4)
    assert fleet.action_space == gymnasium.spaces.MultiDiscrete([4] * 8)
    obs, _ = fleet.reset(seed=0)
    assert obs.shape == (8, 5, 32, 32) and obs.dtype == np.uint8
    assert (obs[:, 0].sum((-1, -2)) == 1).all()  # one position cell per AGV


def test_module_prefix_make_imports_the_package():
    env = gymnasium.make(f"sdqn_torchrl:{ENV_ID}", num_agvs=2)
    assert isinstance(env.unwrapped, RMFSGymEnv)


def test_reset_seed_fixes_the_job():
    env = gymnasium.make(ENV_ID, num_agvs=2, observation="dict")
    first = env.reset(seed=5)[0]["target"]
    assert (env.reset(seed=5)[0]["target"] == first).all()
    others = [env.reset(seed=s)[0]["target"] for s in range(6, 12)]
    assert any((t != first).any() for t in others)


def test_render_is_a_readable_frame():
    env = gymnasium.make(ENV_ID, num_agvs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("action", [[0, 1], 7, [0, 1, 2, 3, 4, 4, 4, 4, 4]])
def test_bad_actions_name_the_problem(action):
    env = gymnasium.make(ENV_ID, num_agvs=8).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="observation must be"):
        RMFSGymEnv(observation="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        RMFSGymEnv(render_mode="human")


def _reference_rollout(layout, num_agvs, seed, actions, pod_map=False):
    """RMFSEnv + BinaryMapEncoder for the given actions: per-step planes, team reward, done."""
    env = RMFSEnv(layout, num_agvs=num_agvs, seed=seed)
    encoder = BinaryMapEncoder(env.layout.shape, pod_map=pod_map, dtype=torch.bool)
    td = env.reset()
    planes, rewards, dones = [encoder.render(td)], [], []
    for action in actions:
        td.set(("agents", "action"), torch.as_tensor(action).reshape(num_agvs))
        td = env.step(td)
        nxt = td["next"]
        planes.append(encoder.render(nxt))
        rewards.append(float(nxt["agents", "reward"].sum()))
        dones.append(bool(nxt["done"]))
        td = step_mdp(td, exclude_action=True)
    return torch.stack(planes).to(torch.uint8), torch.tensor(rewards), torch.tensor(dones)


def test_gymnasium_env_gives_rmfsenv_transitions():
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, size=(60, 3))
    planes, rewards, dones = _reference_rollout("paper", 3, 11, actions)
    env = gymnasium.make(ENV_ID, num_agvs=3)
    obs, _ = env.reset(seed=11)
    got = [obs]
    for i, action in enumerate(actions):
        obs, reward, terminated, truncated, _ = env.step(action)
        got.append(obs)
        assert reward == pytest.approx(float(rewards[i]))
        assert (terminated or truncated) == bool(dones[i])
    assert torch.equal(torch.as_tensor(np.stack(got)), planes)


def test_info_carries_the_job_metrics_of_evaluate_policy():
    """Replaying the planner's actions of a whole job: info's metrics equal evaluate_policy's."""
    seed, agvs = 3, 2
    ref = RMFSEnv(SMALL, num_agvs=agvs, seed=seed)
    metrics = evaluate_policy(
        ref, ShortestPathPolicy(SMALL, seed=0), detect_cycles=False, seed=seed
    )
    assert metrics.finished == [True]
    # the planner's action sequence on the same job
    env_actions = []
    planner = ShortestPathPolicy(SMALL, seed=0)
    ref.set_seed(seed)
    td = ref.reset()
    while True:
        td = planner(td)
        env_actions.append(td["agents", "action"].numpy().copy())
        td = ref.step(td)
        if bool(td["next", "done"]):
            break
        td = step_mdp(td, exclude_action=True)
    env = gymnasium.make(ENV_ID, layout=SMALL, num_agvs=agvs)
    env.reset(seed=seed)
    for action in env_actions:
        _, _, terminated, truncated, info = env.step(action)
    assert terminated and not truncated
    assert info["finished"] and info["completion_degree"] == 1.0
    assert info["action_length"] == metrics.action_length[0]
    assert info["job_steps"] == metrics.makespan[0]
    assert info["collisions"] == metrics.collisions[0] == 0
    assert info["legs_completed"] == metrics.legs_completed[0] == 3 * SMALL.num_pods


@pytest.mark.parametrize("wrap", ["GymEnv", "GymWrapper"])
def test_torchrl_gym_wrappers_give_rmfsenv_transitions(wrap):
    rng = np.random.default_rng(1)
    actions = rng.integers(0, 5, size=(40, 2))
    planes, rewards, dones = _reference_rollout("paper", 2, 7, actions, pod_map=True)
    if wrap == "GymEnv":  # categorical actions: [A] indices
        env = GymEnv(ENV_ID, num_agvs=2, pod_map=True, categorical_action_encoding=True)
        encode = torch.as_tensor
    else:  # torchrl's default for MultiDiscrete: one-hot [A, num_actions]
        env = GymWrapper(gymnasium.make(ENV_ID, num_agvs=2, pod_map=True))
        encode = lambda a: torch.nn.functional.one_hot(torch.as_tensor(a), 5)  # noqa: E731
    assert env.observation_spec["observation"].shape == (2, 6, 16, 16)
    td = env.reset(seed=7)
    got = [td["observation"]]
    for i, action in enumerate(actions):
        td["action"] = encode(action)
        td = env.step(td)
        got.append(td["next", "observation"])
        assert float(td["next", "reward"]) == pytest.approx(float(rewards[i]))
        assert bool(td["next", "done"]) == bool(dones[i])
        td = step_mdp(td)
    assert torch.equal(torch.stack(got), planes)
