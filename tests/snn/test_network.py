"""SpikingQNet: IF dynamics against a hand-written simulation, the two engines, state handling."""

from __future__ import annotations

import copy

import pytest
import sinabs.layers as sl
import torch
from snn_nets import binary_states, dyadic_, tiny_net
from torch import nn

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet


def hand_if(net: nn.Sequential, x, steps, k, spike_mode, readout, v_min, threshold=1.0):
    """The paper's IF network written out: time steps outside, layers inside (the opposite
    order from the simulators), float64, AvgPool kept, membrane floor as max(v, v_min)."""
    layers = [copy.deepcopy(m).double() for m in net]
    with torch.no_grad():
        next(m for m in layers if isinstance(m, (nn.Conv2d, nn.Linear))).weight.mul_(k)
    if readout == "spikes":
        layers.append(nn.ReLU())  # the output IF layer
    x = x.double()
    v = [None] * len(layers)
    total = 0.0
    for _ in range(steps):
        h = x
        for i, layer in enumerate(layers):
            if isinstance(layer, nn.ReLU):
                v[i] = h if v[i] is None else v[i] + h
                if spike_mode == "multi":
                    s = torch.clamp(torch.floor(v[i] / threshold), min=0)
                else:
                    s = (v[i] >= threshold).double()
                v[i] = v[i] - s * threshold
                if v_min is not None:
                    v[i] = torch.clamp(v[i], min=v_min)
                h = s
            else:
                h = layer(h)
        total = total + h
    return total / steps


# ---------------------------------------------------------------- IF dynamics
@pytest.mark.parametrize("spike_mode", ["multi", "single"])
@pytest.mark.parametrize("readout", ["spikes", "membrane"])
@pytest.mark.parametrize("v_min", [-1.0, None])
@pytest.mark.parametrize("engine", ["fast", "sinabs"])
def test_matches_hand_written_if(spike_mode, readout, v_min, engine):
    net = tiny_net()
    x = binary_states(24, shape=(2, 4, 4), density=0.5).reshape(2, 12, 2, 4, 4)
    for steps, k in [(4, 3.0), (1, 1.0), (8, 2.5)]:  # T a power of 2: /T is exact
        snn = SpikingQNet.from_ann(
            net,
            timesteps=steps,
            first_layer_scale=k,
            spike_mode=spike_mode,
            readout=readout,
            min_v_mem=v_min,
            engine=engine,
            chunk_size=5,  # exercises the fast engine's chunking
        )
        expected = hand_if(net, x.reshape(24, 2, 4, 4), steps, k, spike_mode, readout, v_min)
        expected = expected.reshape(2, 12, 3)
        out = snn(x)
        assert out.shape == (2, 12, 3) and out.dtype == torch.float32
        assert torch.equal(out.double(), expected), (steps, k)
    if readout == "spikes":
        assert (out * steps).frac().eq(0).all()  # spike counts / T


@pytest.mark.parametrize(
    ("k", "spike_mode", "readout", "expected"),
    [
        # hidden current 0.6: v = .6, 1.2 -> spike, .8, 1.4 -> spike: 2 spikes / 4 steps
        (1.0, "multi", "membrane", 0.5),
        (1.0, "multi", "spikes", 0.5),
        # current 1.2: one spike every step
        (2.0, "multi", "membrane", 1.0),
        # current 1.8: multi-spike emits floor(v): 1 (v=.8), 2 (.6), 2 (.4), 2 (.2) -> 7 / 4
        (3.0, "multi", "membrane", 1.75),
        # single-spike: at most one per step, the surplus piles up in v: 4 / 4
        (3.0, "single", "membrane", 1.0),
        (3.0, "single", "spikes", 1.0),
    ],
)
def test_single_neuron_by_hand(k, spike_mode, readout, expected):
    net = nn.Sequential(nn.Linear(1, 1, bias=False), nn.ReLU(), nn.Linear(1, 1, bias=False))
    with torch.no_grad():
        net[0].weight.fill_(0.6)
        net[2].weight.fill_(1.0)
    snn = SpikingQNet.from_ann(
        net, timesteps=4, first_layer_scale=k, spike_mode=spike_mode, readout=readout
    )
    for engine in ("fast", "sinabs"):
        snn.engine = engine
        assert snn(torch.ones(1, 1)).item() == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("spike_mode", ["multi", "single"])
@pytest.mark.parametrize("readout", ["spikes", "membrane"])
def test_engines_agree_on_paper_net(spike_mode, readout):
    torch.manual_seed(0)
    ann = dyadic_(PaperQNet(5, 5, bias=False))
    steps = 4 if spike_mode == "multi" else 16  # single spikes need longer to reach the output
    snn = SpikingQNet.from_ann(
        ann, timesteps=steps, first_layer_scale=7.0, spike_mode=spike_mode, readout=readout
    )
    states = binary_states(40)
    fast = snn(states)
    snn.engine = "sinabs"
    reference = snn(states)
    assert torch.equal(fast, reference)
    assert fast.abs().sum() > 0  # the network is active, so the comparison means something


def test_each_decision_starts_at_rest():
    torch.manual_seed(1)
    snn = SpikingQNet.from_ann(dyadic_(PaperQNet(5, 5, bias=False)), first_layer_scale=5.0)
    states = binary_states(6)
    for engine in ("fast", "sinabs"):
        snn.engine = engine
        alone = torch.stack([snn(s) for s in states])  # batch 1, one after the other
        assert torch.equal(snn(states), alone)
        assert torch.equal(snn(states), snn(states))
    # the sinabs engine leaves no batch-shaped state behind (state_dict, next batch size)
    for layer in snn.spiking_net:
        if isinstance(layer, sl.IAFSqueeze):
            assert layer.v_mem.shape == (0,)


def test_inference_mode_then_autograd_mode():
    snn = SpikingQNet.from_ann(PaperQNet(5, 5, bias=False), engine="sinabs")
    states = binary_states(3)
    with torch.inference_mode():
        first = snn(states)
    assert torch.equal(snn(states).detach(), first)  # no stale inference tensors in the states


def test_timesteps_setter_and_state_dict_roundtrip():
    ann = PaperQNet(5, 4, bias=False)
    snn = SpikingQNet.from_ann(ann, timesteps=4, first_layer_scale=3.0)
    snn.timesteps = 8
    assert all(m.num_timesteps == 8 for m in snn.spiking_net if isinstance(m, sl.IAFSqueeze))
    states = binary_states(5)
    snn(states)
    other = SpikingQNet.from_ann(PaperQNet(5, 4, bias=False), timesteps=8, first_layer_scale=3.0)
    other.load_state_dict(snn.state_dict())
    assert torch.equal(other(states), snn(states))
    with pytest.raises(ValueError, match="timesteps"):
        snn.timesteps = 0
