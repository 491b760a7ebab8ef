"""QMIX (``algo=qmix``): torchrl's QMixer + QMixerLoss on the global state, on the shared skeleton."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch.nn import functional as F

from sdqn_torchrl.config import QMIXConfig, TrainConfig
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.training import load_qnet, make_env
from sdqn_torchrl.training.qmix import build_qmix_objective, make_qmix_mixer, train_qmix
from sdqn_torchrl.training.value_decomposition import team_transitions
from tests.training.team_runs import run_sdqn_train, team_config


def qmix_config(**algo) -> TrainConfig:
    """A QMIX run of a few seconds: 4 warehouses x 2 AGVs, 128 frames, short evaluations."""
    return team_config(QMIXConfig(mixing_embed_dim=8), **algo)


def test_team_transitions_keep_the_state_now_and_next():
    cfg = qmix_config()
    batch = make_env(cfg, 3, seed=0).rollout(5, break_when_any_done=False)
    samples = team_transitions(batch, global_state=True)
    assert samples["state"].shape == samples["next", "state"].shape == (15, 7, 16, 16)
    assert samples["state"].dtype == torch.bool  # the replay stays compact
    torch.testing.assert_close(
        samples["next", "reward"], batch["next", "agents", "reward"].sum(-2).reshape(15, 1)
    )


def test_the_mixer_is_monotonic_in_every_agv_and_depends_on_the_state():
    torch.manual_seed(0)
    mixer = make_qmix_mixer(qmix_config(), num_agvs=2, device="cpu")
    state = torch.rand(64, 7, 16, 16) < 0.1

    def team(values: torch.Tensor, s: torch.Tensor = state) -> torch.Tensor:
        td = TensorDict({"agents": {"chosen_action_value": values}, "state": s}, [64])
        return mixer(td)["chosen_action_value"]

    values = torch.randn(64, 2, 1)
    for agent in range(2):
        more = values.clone()
        more[:, agent] += 0.5
        assert (team(more) >= team(values) - 1e-6).all()
    assert not torch.allclose(team(values), team(values, ~state))


def test_the_loss_is_qmix_s_one_step_target_on_the_mixed_value():
    torch.manual_seed(0)
    cfg = qmix_config(loss_function="l2", gamma=0.9)
    net = PaperQNet(5, 5)
    loss_module, _, _ = build_qmix_objective(cfg, net, num_agvs=2, num_actions=5)
    b, a = 6, 2
    obs, next_obs = torch.rand(b, a, 5, 16, 16) < 0.1, torch.rand(b, a, 5, 16, 16) < 0.1
    state, next_state = torch.rand(b, 7, 16, 16) < 0.1, torch.rand(b, 7, 16, 16) < 0.1
    action = torch.randint(0, 5, (b, a))
    reward = torch.randn(b, 1)
    terminated = torch.zeros(b, 1, dtype=torch.bool)
    terminated[2] = True
    sample = TensorDict(
        {
            "agents": TensorDict({"observation": obs, "action": action}, [b, a]),
            "state": state,
            "next": TensorDict(
                {
                    "agents": TensorDict({"observation": next_obs}, [b, a]),
                    "state": next_state,
                    "reward": reward,
                    "done": terminated.clone(),
                    "terminated": terminated,
                },
                [b],
            ),
        },
        [b],
    )
    loss = loss_module(sample)["loss"]
    mixer = make_qmix_mixer(cfg, 2, "cpu").module
    mixer.load_state_dict(loss_module.mixer_network.module.state_dict())
    with torch.no_grad():  # the target networks start as copies of the online ones
        q = net(obs.flatten(0, 1).float()).view(b, a, 5)
        team = mixer(q.gather(-1, action.unsqueeze(-1)), state).squeeze(-1)
        next_q = net(next_obs.flatten(0, 1).float()).view(b, a, 5).max(-1, keepdim=True).values
        next_team = mixer(next_q, next_state).squeeze(-1)
        target = reward.squeeze(-1) + 0.9 * next_team * (~terminated).squeeze(-1).float()
    torch.testing.assert_close(loss, F.mse_loss(team, target), rtol=1e-4, atol=1e-5)


def test_train_qmix_runs_and_writes_a_shared_q_network(tmp_path):
    run = tmp_path / "run"
    summary = train_qmix(qmix_config(), run)
    assert summary["algo"] == "qmix" and summary["frames"] == 128 and summary["updates"] == 4
    assert torch.isfinite(torch.tensor(summary["loss"]))
    load_qnet(qmix_config(), run / "policy_best.pt")  # the stages load it as a DDQN network


def test_a_bad_mixing_width_is_a_clear_error():
    with pytest.raises(ValueError, match="algo.mixing_embed_dim must be >= 1"):
        make_qmix_mixer(qmix_config(mixing_embed_dim=0), num_agvs=2, device="cpu")


def test_sdqn_train_algo_qmix_runs(tmp_path):
    args = [
        "algo=qmix",
        "env.num_agvs=2",
        "env.num_envs=4",
        "algo.total_frames=64",
        "algo.frames_per_batch=64",
        "algo.init_random_frames=32",
        "algo.batch_size=16",
        "algo.buffer_size=500",
        "algo.mixing_embed_dim=8",
        "eval.jobs=1",
        "eval.max_steps=20",
        "progress=false",
        "logger=none",
    ]
    summary = run_sdqn_train(tmp_path, args)
    assert summary["algo"] == "qmix" and summary["frames"] == 64 and summary["updates"] == 2
