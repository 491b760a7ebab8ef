"""ANN-to-SNN conversion: structure, first-layer scale, biases, refused networks, AvgPool -> SumPool."""

from __future__ import annotations

import copy

import pytest
import sinabs.layers as sl
import torch
from snn_nets import binary_states, dyadic_
from torch import nn

from sdqn_torchrl.modules.qnet import DuelingQNet, PaperQNet
from sdqn_torchrl.snn import SpikingQNet, avgpool_to_sumpool, conversion_rate, spiking_q_values
from tests.export.export_nets import binary_states as float_states
from tests.export.export_nets import paper_snn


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


@pytest.fixture(scope="module")
def snn():
    return paper_snn(first_layer_scale=7.0)


def test_avgpool_to_sumpool_is_exact_for_the_paper_pools(snn):
    summed = avgpool_to_sumpool(snn)
    assert not any(isinstance(m, nn.AvgPool2d) for m in summed)
    assert sum(isinstance(m, sl.SumPool2d) for m in summed) == 3
    assert torch.equal(summed[7].weight, snn[7].weight / 4)  # conv after the 2x2 pooling
    assert torch.equal(summed[17].weight, snn[17].weight / 16)  # 1x1 conv after the 4x4 pooling
    states = float_states(8)
    assert torch.equal(spiking_q_values(summed, states), spiking_q_values(snn, states))
    assert isinstance(snn[6], nn.AvgPool2d)  # the input network is untouched


def test_avgpool_before_a_nonlinearity_is_rejected():
    seq = nn.Sequential(
        nn.Conv2d(1, 2, 3),
        sl.IAFSqueeze(num_timesteps=1),
        nn.AvgPool2d(2),
        sl.IAFSqueeze(num_timesteps=1),
    )
    with pytest.raises(ValueError, match="cannot be moved into the weights"):
        avgpool_to_sumpool(seq)


def test_one_avgpool_to_sumpool_for_anns_and_converted_networks():
    # SpikingQNet.from_ann rewrites the ANN's pools before sinabs.from_model; the NIR export
    # rewrites a network converted with sum_pool=False: the same function gives the same layers.
    ann = dyadic_(PaperQNet(5, 5, bias=False))
    summed = SpikingQNet.from_ann(ann, first_layer_scale=7.0).spiking_net
    averaged = SpikingQNet.from_ann(ann, first_layer_scale=7.0, sum_pool=False).spiking_net
    assert any(isinstance(m, nn.AvgPool2d) for m in averaged)
    rewritten = avgpool_to_sumpool(averaged)
    assert [type(m) for m in rewritten] == [type(m) for m in summed]
    for a, b in zip(rewritten.parameters(), summed.parameters(), strict=True):
        assert torch.equal(a, b)
