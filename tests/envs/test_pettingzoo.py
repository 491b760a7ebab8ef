"""The PettingZoo door: PettingZoo's own API and seed tests, and torchrl's PettingZooWrapper."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout  # noqa: E402
from sdqn_torchrl.envs.pettingzoo import RMFSParallelEnv, parallel_env  # noqa: E402
from sdqn_torchrl.transforms import BinaryMapEncoder  # noqa: E402

# 5 rows of 10 blocks of 4x1 pod spots with two-lane aisles: 32x32 cells, 200 pods, 9 stations
GRID_32 = WarehouseLayout.grid(5, 10, block_shape=(4, 1), aisle_width=2, start_cells=32)
# two AGVs finish its three pods within a few hundred random masked moves
SMALL = WarehouseLayout.from_ascii("@.@.@\n.PP.P\n.....\n..S.S\n")

FLEETS = [
    pytest.param("paper", 1, id="paper-1"),
    pytest.param("paper", 2, id="paper-2"),
    pytest.param("paper", 8, id="paper-8"),
    pytest.param(GRID_32, 32, id="grid32x32-32"),
]


@pytest.fixture(autouse=True)
def _one_thread_and_no_version_warning():
    # one warehouse steps small tensors: one thread is as fast, and a second one stalls on
    # every kernel while another process keeps a core busy
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    # torchrl warns that it was tested against another PettingZoo release; the tests say more
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        yield
    torch.set_num_threads(threads)


def test_the_generated_layout_is_32x32_for_32_agvs():
    assert GRID_32.shape == (32, 32) and len(GRID_32.start_cells) == 32


@pytest.mark.parametrize(("layout", "num_agvs"), FLEETS)
def test_parallel_api_test_passes_without_warnings(layout, num_agvs):
    env = RMFSParallelEnv(layout=layout, num_agvs=num_agvs, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports soft failures as warnings
        parallel_api_test(env, num_cycles=1000)


@pytest.mark.parametrize(("layout", "max_steps"), [(SMALL, 18_000), ("paper", 50)])
def test_parallel_api_test_passes_through_episode_ends(layout, max_steps):
    # SMALL: the job is done (terminated); paper at 50 steps: truncated
    env = RMFSParallelEnv(layout=layout, num_agvs=2, max_steps=max_steps, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=1000)
    assert env.agents == []


@pytest.mark.parametrize(("layout", "num_agvs"), FLEETS)
def test_parallel_seed_test_passes(layout, num_agvs):
    # max_steps bounds the test's episode (it steps until an agent is done)
    parallel_seed_test(lambda: RMFSParallelEnv(layout=layout, num_agvs=num_agvs, max_steps=150))


def _encoded_native(num_agvs: int, seed: int | None = None, **kwargs) -> TransformedEnv:
    encoder = BinaryMapEncoder((16, 16), dtype=torch.uint8)
    return TransformedEnv(RMFSEnv("paper", num_agvs=num_agvs, seed=seed, **kwargs), encoder)


def test_reset_seed_behaves_like_the_rmfs_env_seed():
    native = _encoded_native(3, seed=7)
    by_construction = RMFSParallelEnv(num_agvs=3, seed=7)
    by_reset = RMFSParallelEnv(num_agvs=3, seed=123)
    for first in (True, False):  # the first reset, then the stream goes on alike
        planes = native.reset()["agents", "observation"].numpy()
        obs, _ = by_construction.reset()
        other, _ = by_reset.reset(seed=7) if first else by_reset.reset()
        for i, agent in enumerate(by_construction.possible_agents):
            np.testing.assert_array_equal(obs[agent]["observation"], planes[i])
            np.testing.assert_array_equal(other[agent]["observation"], planes[i])
    torch.manual_seed(11)
    unseeded = RMFSParallelEnv(num_agvs=3).reset()[0]
    torch.manual_seed(11)
    planes = _encoded_native(3).reset()["agents", "observation"].numpy()
    np.testing.assert_array_equal(unseeded["agv_2"]["observation"], planes[2])


def test_observations_actions_and_infos_follow_the_spaces():
    env = parallel_env(num_agvs=4, num_actions=4, pod_map=True, seed=0)
    obs, infos = env.reset()
    native = RMFSEnv("paper", num_agvs=4, num_actions=4, seed=0).reset()
    mask = native["agents", "action_mask"][:, :4].to(torch.int8).numpy()
    for i, agent in enumerate(env.possible_agents):
        assert env.observation_space(agent).contains(obs[agent])
        assert obs[agent]["observation"].shape == (6, 16, 16)
        np.testing.assert_array_equal(obs[agent]["action_mask"], mask[i])
        np.testing.assert_array_equal(infos[agent]["action_mask"], mask[i])
        assert env.action_space(agent) == gymnasium.spaces.Discrete(4)
    obs, rewards, terminations, truncations, infos = env.step(dict.fromkeys(env.agents, 0))
    assert set(rewards) == set(env.possible_agents)
    assert all(isinstance(r, float) for r in rewards.values())
    info = infos["agv_1"]
    assert info["job_steps"] == 1 and info["completion_degree"] == 0.0
    assert {"action_length", "collisions", "legs_completed", "finished", "goal_reached"} <= set(
        info
    )
    assert not any(terminations.values()) and not any(truncations.values())


def test_render_is_an_rgb_frame():
    env = RMFSParallelEnv(num_agvs=2, render_mode="rgb_array", seed=0)
    env.reset()
    frame = env.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("num_agvs", [1, 3])
def test_torchrl_wrapper_gives_the_rmfs_env_transitions(num_agvs):
    """Same seed, same actions: PettingZooWrapper over the env steps exactly as RMFSEnv does."""
    steps, seed = 60, 4
    agents = [f"agv_{i}" for i in range(num_agvs)]
    wrapped = PettingZooWrapper(
        RMFSParallelEnv(SMALL, num_agvs=num_agvs, max_steps=steps, info_action_mask=False),
        group_map={"agents": agents},
    )
    encoder = BinaryMapEncoder(SMALL.shape, dtype=torch.uint8)
    native = TransformedEnv(RMFSEnv(SMALL, num_agvs=num_agvs, max_steps=steps, seed=seed), encoder)
    actions = torch.randint(0, 5, (steps, num_agvs), generator=torch.Generator().manual_seed(0))

    pz, td = wrapped.reset(seed=seed), native.reset()
    rewards, goals = [], 0
    for t in range(steps):
        np.testing.assert_array_equal(
            pz["agents", "observation", "observation"], td["agents", "observation"]
        )
        assert torch.equal(pz["agents", "action_mask"], td["agents", "action_mask"])
        pz = wrapped.step(pz.set(("agents", "action"), actions[t]))
        td = native.step(td.set(("agents", "action"), actions[t]))
        nxt_pz, nxt = pz["next"], td["next"]
        np.testing.assert_array_equal(
            nxt_pz["agents", "observation", "observation"], nxt["agents", "observation"]
        )
        assert torch.equal(nxt_pz["agents", "reward"], nxt["agents", "reward"])
        for key in ("done", "terminated", "truncated"):
            assert torch.equal(nxt_pz[key], nxt[key]), (t, key)
        # PettingZoo ends an agent with the episode; a leg end is the info's goal_reached
        assert torch.equal(nxt_pz["agents", "terminated"], nxt["terminated"].expand(num_agvs, 1))
        goal = nxt_pz["agents", "info", "goal_reached"].bool().unsqueeze(-1)
        assert torch.equal(goal, nxt["agents", "goal_reached"])
        assert int(nxt_pz["agents", "info", "job_steps"][0]) == int(nxt["job_steps"])
        rewards.append(nxt["agents", "reward"])
        goals += int(goal.sum())
        pz, td = step_mdp(pz), step_mdp(td)
    rewards = torch.stack(rewards)
    # the actions exercised both reward kinds and ran into the truncation
    assert goals > 0 and (rewards < 0).any() and bool(nxt["truncated"])


def test_bad_input_names_the_problem():
    env = RMFSParallelEnv(num_agvs=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"agv_0": 0, "agv_1": 0})
    env.reset()
    with pytest.raises(ValueError, match=r"missing \['agv_1'\]"):
        env.step({"agv_0": 0})
    with pytest.raises(ValueError, match=r"unknown \['agv_9'\]"):
        env.step({"agv_0": 0, "agv_1": 0, "agv_9": 0})
    with pytest.raises(ValueError, match="action"):
        env.step({"agv_0": 7, "agv_1": 0})
    with pytest.raises(TypeError, match="dict agent -> action"):
        env.step([0, 0])
    with pytest.raises(KeyError, match="agv_0 .. agv_1"):
        env.observation_space("robot_0")
    with pytest.raises(ValueError, match="render_mode"):
        RMFSParallelEnv(render_mode="human")
    with pytest.raises(TypeError, match="seed must be an integer"):
        RMFSParallelEnv(seed="0")
    ended = RMFSParallelEnv(num_agvs=1, max_steps=1, seed=0)
    ended.reset()
    ended.step({"agv_0": 4})
    with pytest.raises(RuntimeError, match="episode is over"):
        ended.step({"agv_0": 4})
