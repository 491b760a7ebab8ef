"""to_spiking_policy: the SNN swapped into a trained QValueActor, keys and exploration kept."""

from __future__ import annotations

import pytest
import torch
from snn_nets import binary_states, dyadic_
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueActor

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, to_spiking_policy


def multi_agent_actor(net: nn.Module) -> QValueActor:
    return QValueActor(
        net,
        in_keys=[("agents", "observation")],
        spec=Categorical(5),
        action_space="categorical",
        action_key=("agents", "action"),
        action_value_key=("agents", "action_value"),
        chosen_action_value_key=("agents", "chosen_action_value"),
    )


def fake_agents_td(n: int = 4, agents: int = 3) -> TensorDict:
    obs = binary_states(n * agents).float().reshape(n, agents, 5, 16, 16)
    return TensorDict(
        {"agents": TensorDict({"observation": obs}, batch_size=[n, agents])}, batch_size=[n]
    )


def test_to_spiking_policy_swaps_the_value_network():
    torch.manual_seed(6)
    ann = dyadic_(PaperQNet(5, 5, bias=False))
    actor = multi_agent_actor(ann)
    spiking = to_spiking_policy(actor, timesteps=4, first_layer_scale=7.0)
    assert actor.module[0].module is ann  # the ANN policy is unchanged
    snn = spiking.module[0].module
    assert isinstance(snn, SpikingQNet) and snn.first_layer_scale == 7.0
    td = spiking(fake_agents_td())
    action = td.get(("agents", "action"))
    assert action.shape == (4, 3) and action.dtype == torch.int64
    assert Categorical(5).is_in(action)
    values = td.get(("agents", "action_value"))
    assert torch.equal(values, snn(td.get(("agents", "observation"))))
    assert torch.equal(action, values.argmax(-1))
    ann_td = actor(fake_agents_td())
    assert ann_td.get(("agents", "action_value")).shape == values.shape


def test_to_spiking_policy_with_given_snn_and_exploration():
    ann = PaperQNet(5, 5, bias=False)
    actor = multi_agent_actor(ann)
    snn = SpikingQNet.from_ann(ann, first_layer_scale=3.0, spike_mode="single")
    explore = EGreedyModule(
        Categorical(5), eps_init=0.0, eps_end=0.0, action_key=("agents", "action")
    )
    policy = TensorDictSequential(actor, explore)
    spiking = to_spiking_policy(policy, snn)
    assert spiking[0].module[0].module is snn
    assert spiking(fake_agents_td()).get(("agents", "action")).shape == (4, 3)
    with pytest.raises(ValueError, match="either"):
        to_spiking_policy(actor, snn, timesteps=4)
    with pytest.raises(ValueError, match="QValueModule"):
        to_spiking_policy(actor.module[0], timesteps=4)
