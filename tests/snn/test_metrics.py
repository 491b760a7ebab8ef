"""The conversion rate: ties and silent outputs are misses, networks or their outputs."""

from __future__ import annotations

import pytest
import torch
from snn_nets import binary_states, tiny_net
from tensordict import TensorDict
from torch import nn

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, conversion_rate, conversion_stats, tied_fraction


def test_conversion_rate_of_snn_against_itself():
    torch.manual_seed(4)
    snn = SpikingQNet.from_ann(PaperQNet(5, 5, bias=False), first_layer_scale=7.0)
    states = binary_states(50)

    # against itself the SNN agrees everywhere except where its own top output is tied
    stats = conversion_stats(snn, snn, states, batch_size=7)
    assert stats["cr"] == pytest.approx(1.0 - stats["tied_fraction"])
    td = TensorDict({("agents", "observation"): states.reshape(10, 5, 5, 16, 16)}, [10])
    assert conversion_rate(snn, snn, td, key=("agents", "observation")) == stats["cr"]
    ann = PaperQNet(5, 5, bias=False)
    assert conversion_rate(ann, ann, states, batch_size=7) == 1.0  # float outputs never tie


def test_conversion_rate_counts_disagreements():
    class Fixed(nn.Module):
        def __init__(self, action):
            super().__init__()
            self.action = action

        def forward(self, x):
            return nn.functional.one_hot(
                torch.full(x.shape[:-3], self.action, dtype=torch.long), 5
            ).float()

    states = binary_states(8)
    assert conversion_rate(Fixed(1), Fixed(1), states) == 1.0
    assert conversion_rate(Fixed(1), Fixed(2), states) == 0.0
    with pytest.raises(ValueError, match="at least one"):
        conversion_rate(Fixed(1), Fixed(1), states[:0])


def test_conversion_rate_high_at_many_steps():
    # rate coding converges: a distilled-like margin is not needed for a tiny exact network
    net = tiny_net(seed=5)
    states = binary_states(200, shape=(2, 4, 4), density=0.5)
    low = SpikingQNet.from_ann(net, timesteps=1)
    high = SpikingQNet.from_ann(net, timesteps=256)
    assert conversion_rate(net, high, states) >= conversion_rate(net, low, states)
    assert conversion_rate(net, high, states) > 0.9


def test_conversion_rate_counts_ties_and_silent_outputs_as_misses():
    """Issue 11: argmax turned a silent SNN (all-zero outputs) into action 0, so its "CR" was
    the reference's frequency of action 0."""

    class Fixed(nn.Module):
        def __init__(self, rows):
            super().__init__()
            self.rows = rows
            self.anchor = nn.Parameter(torch.zeros(()))

        def forward(self, x):
            return self.rows[: x.shape[0]].to(x.dtype)

    states = torch.zeros(4, 5, 16, 16)
    ann_q = torch.tensor([[2.0, 1, 0, 0], [3.0, 0, 1, 0], [0.0, 5, 1, 0], [0.0, 0, 4, 1]])
    snn_q = torch.tensor([[0.0, 0, 0, 0], [1.0, 1, 0, 0], [0.0, 2, 1, 0], [0.0, 0, 3, 1]])
    stats = conversion_stats(Fixed(ann_q), Fixed(snn_q), states)
    # state 0: silent (argmax would say 0 = the ANN's action); state 1: tie 0/1; 2 and 3 agree
    assert stats["cr"] == 0.5
    assert stats["tied_fraction"] == 0.5 and stats["silent_fraction"] == 0.25
    assert conversion_rate(Fixed(ann_q), Fixed(snn_q), states) == 0.5
    assert conversion_rate(ann_q, snn_q) == 0.5  # on outputs computed elsewhere: the same rule
    assert conversion_rate(ann_q, torch.zeros(4, 4)) == 0.0


def test_conversion_rate():
    q = torch.tensor([[0.0, 1.0, 0.5], [2.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    assert conversion_rate(q, q.argmax(-1)) == 1.0
    assert conversion_rate(q, torch.tensor([1, 1, 1])) == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="different shapes"):
        conversion_rate(q, torch.tensor([1, 1]))
    counts = torch.tensor([[0.0, 0.0, 0.0], [2.0, 2.0, 1.0], [0.0, 3.0, 1.0], [1.0, 0.0, 0.0]])
    assert tied_fraction(counts) == 0.5


def test_networks_and_outputs_are_not_mixed():
    ann = PaperQNet(5, 5, bias=False)
    with pytest.raises(TypeError, match="needs the states"):
        conversion_rate(ann, ann)
    with pytest.raises(TypeError, match="without states"):
        conversion_rate(torch.zeros(2, 5), torch.zeros(2, 5), binary_states(2))
    with pytest.raises(ValueError, match="at least one decision"):
        conversion_rate(torch.zeros(0, 5), torch.zeros(0, 5))
