"""SpikingQNet: conversion, IF dynamics, engines, policy swap and the conversion rate."""

from __future__ import annotations

import copy

import pytest
import sinabs.layers as sl
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueActor

from sdqn_torchrl.modules.qnet import DuelingQNet, PaperQNet
from sdqn_torchrl.modules.snn import SpikingQNet, conversion_rate, to_spiking_policy


def dyadic_(net: nn.Module, bits: int = 6) -> nn.Module:
    """Round weights to multiples of 2^-bits: with binary inputs every sum is then exact in fp32,
    so simulations that add in different orders or batch sizes agree bit for bit."""
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.round(p * 2**bits) / 2**bits)
    return net


def binary_states(n: int, shape=(5, 16, 16), density: float = 0.08, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    return torch.rand((n, *shape), generator=generator) < density


def tiny_net(seed: int = 0) -> nn.Sequential:
    """2x4x4 input -> conv, ReLU, avg-pool, 1x1 conv, ReLU, flatten, linear: 3 actions."""
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(2, 3, 3, padding=1, bias=False),
        nn.ReLU(),
        nn.AvgPool2d(2),
        nn.Conv2d(3, 4, 1, bias=False),
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(16, 3, bias=False),
    )
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randint(-6, 9, p.shape) / 8.0)  # dyadic: exact arithmetic
    return net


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


# ---------------------------------------------------------------- conversion
def test_conversion_structure():
    ann = PaperQNet(5, 5, bias=False)
    before = copy.deepcopy(ann.state_dict())
    snn = SpikingQNet.from_ann(ann, timesteps=4, first_layer_scale=7.0)
    for key, value in ann.state_dict().items():  # the ANN is untouched
        assert torch.equal(value, before[key])
    layers = list(snn.spiking_net)
    assert torch.equal(layers[0].weight, 7.0 * ann.net[0].weight)
    assert not any(isinstance(m, nn.AvgPool2d) for m in layers)
    assert sum(isinstance(m, sl.SumPool2d) for m in layers) == 3
    # the conv after each 2x2 / 4x4 sum pooling carries the 1/k^2 of the average
    assert torch.equal(layers[7].weight, ann.net[7].weight / 4)
    assert torch.equal(layers[17].weight, ann.net[17].weight / 16)
    # every weight layer feeds an IF layer (Speck's conv -> IAF cores); no biases
    for i, layer in enumerate(layers):
        if isinstance(layer, (nn.Conv2d, nn.Linear)):
            assert layer.bias is None
            assert isinstance(layers[i + 1], sl.IAFSqueeze)
    iaf = [m for m in layers if isinstance(m, sl.IAFSqueeze)]
    assert len(iaf) == 9
    assert all(float(m.spike_threshold) == 1.0 and m.num_timesteps == 4 for m in iaf)
    assert snn.input_shape == (5, 16, 16) and snn.num_actions == 5
    assert snn.spike_mode == "multi"


def test_sum_pooling_is_exact():
    torch.manual_seed(2)
    ann = PaperQNet(5, 5, bias=False)  # not dyadic: the 1/4 and 1/16 are powers of two
    states = binary_states(16)
    kwargs = dict(first_layer_scale=5.0, readout="membrane", engine="sinabs")
    summed = SpikingQNet.from_ann(ann, **kwargs)
    averaged = SpikingQNet.from_ann(ann, sum_pool=False, **kwargs)
    assert any(isinstance(m, nn.AvgPool2d) for m in averaged.spiking_net)
    assert torch.equal(summed(states), averaged(states))
    averaged.engine = "fast"
    assert torch.allclose(averaged(states), summed(states))


@pytest.mark.parametrize("k", [3.0, 5.0, 7.0])
def test_first_layer_scaling_keeps_ann_argmax(k):
    torch.manual_seed(3)
    ann = PaperQNet(5, 5, bias=False).eval()
    scaled = copy.deepcopy(ann)
    with torch.no_grad():
        scaled.net[0].weight.mul_(k)
    states = binary_states(256).float()
    q, q_scaled = ann(states), scaled(states)
    # a bias-free ReLU network is positively homogeneous: f(kx) = k f(x)
    assert torch.allclose(q_scaled, k * q, rtol=1e-4, atol=1e-6)
    assert torch.equal(q_scaled.argmax(-1), q.argmax(-1))
    assert conversion_rate(ann, scaled, states) == 1.0


def test_biases_refused_unless_dropped():
    ann = PaperQNet(5, 5, bias=True)
    snn = SpikingQNet.from_ann(ann)  # kaiming init: all biases zero, dropping them is exact
    assert all(m.bias is None for m in snn.spiking_net if isinstance(m, nn.Conv2d))
    with torch.no_grad():
        ann.net[2].bias.fill_(0.1)
    with pytest.raises(ValueError, match=r"layer 2.*drop_bias=True.*argmax.*distil"):
        SpikingQNet.from_ann(ann)
    dropped = SpikingQNet.from_ann(ann, drop_bias=True)
    assert all(m.bias is None for m in dropped.spiking_net if isinstance(m, nn.Conv2d))
    assert ann.net[2].bias is not None  # the ANN keeps its biases


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"first_layer_scale": 0.0}, ValueError, "first_layer_scale"),
        ({"first_layer_scale": -3}, ValueError, "first_layer_scale"),
        ({"first_layer_scale": float("nan")}, ValueError, "first_layer_scale"),
        ({"first_layer_scale": "7"}, TypeError, "first_layer_scale"),
        ({"timesteps": 0}, ValueError, "timesteps"),
        ({"timesteps": -4}, ValueError, "timesteps"),
        ({"timesteps": 2.5}, ValueError, "timesteps"),
        ({"spike_mode": "burst"}, ValueError, "spike_mode.*multi.*single"),
        ({"readout": "rate"}, ValueError, "readout"),
        ({"threshold": 0.0}, ValueError, "threshold"),
        ({"engine": "cuda"}, ValueError, "engine"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        SpikingQNet.from_ann(PaperQNet(5, 5, bias=False), **kwargs)


@pytest.mark.parametrize(
    "layer", [nn.BatchNorm2d(4), nn.MaxPool2d(2), nn.Sigmoid(), nn.LeakyReLU(), nn.Dropout()]
)
def test_unsupported_layers(layer):
    net = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1, bias=False), layer, nn.ReLU(), nn.Flatten())
    with pytest.raises(TypeError, match=type(layer).__name__):
        SpikingQNet.from_ann(net)


def test_branched_network_refused():
    with pytest.raises(TypeError, match="DuelingQNet.*value.*advantage"):
        SpikingQNet.from_ann(DuelingQNet(5, 5, bias=False))


def test_overlapping_pooling_needs_avgpool():
    net = nn.Sequential(
        nn.Conv2d(2, 4, 3, padding=1, bias=False),
        nn.ReLU(),
        nn.AvgPool2d(3, stride=1),
        nn.Conv2d(4, 3, 2, bias=False),
        nn.Flatten(),
    )
    with pytest.raises(ValueError, match="sum_pool=False"):
        SpikingQNet.from_ann(net)
    snn = SpikingQNet.from_ann(net, sum_pool=False)
    assert snn(torch.ones(2, 2, 4, 4)).shape == (2, 3)


def test_wrong_input_shape():
    snn = SpikingQNet.from_ann(PaperQNet(5, 5, bias=False))
    with pytest.raises(ValueError, match=r"\[\.\.\., 5, H, W\]"):
        snn(torch.zeros(2, 4, 16, 16))
    assert snn(torch.zeros(0, 3, 5, 16, 16)).shape == (0, 3, 5)


# ---------------------------------------------------------------- conversion rate
def test_conversion_rate_of_snn_against_itself():
    torch.manual_seed(4)
    snn = SpikingQNet.from_ann(PaperQNet(5, 5, bias=False), first_layer_scale=7.0)
    states = binary_states(50)
    from sdqn_torchrl.modules.snn import conversion_stats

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


# ---------------------------------------------------------------- policy swap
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


def test_works_with_export_helpers():
    # the export code reads .spiking_net / .timesteps and sums the output over time
    from sdqn_torchrl.export.spiking import infer_input_shape, spiking_q_values

    torch.manual_seed(7)
    snn = SpikingQNet.from_ann(dyadic_(PaperQNet(5, 5, bias=False)), first_layer_scale=7.0)
    states = binary_states(12)
    assert infer_input_shape(snn) == (5, 16, 16)
    assert torch.equal(spiking_q_values(snn, states), snn(states) * snn.timesteps)


def test_conversion_rate_counts_ties_and_silent_outputs_as_misses():
    """Issue 11: argmax turned a silent SNN (all-zero outputs) into action 0, so its "CR" was
    the reference's frequency of action 0."""
    from sdqn_torchrl import export
    from sdqn_torchrl.modules.snn import conversion_stats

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
    assert export.conversion_rate(ann_q, snn_q) == 0.5  # the export's CR is the same rule
    assert export.conversion_rate(ann_q, torch.zeros(4, 4)) == 0.0
