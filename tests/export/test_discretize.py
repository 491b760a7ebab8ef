"""Chip quantisation: integer 8-bit weights, 16-bit thresholds, sinabs-identical, function kept."""

from __future__ import annotations

import pytest
import sinabs
import sinabs.layers as sl
import torch
from export_nets import binary_states, paper_snn
from torch import nn

from sdqn_torchrl.export import (
    STATE_BITS,
    WEIGHT_BITS,
    chip_layers,
    discretize_for_speck,
    prepare_chip_network,
)
from sdqn_torchrl.snn import spiking_q_values


@pytest.fixture(scope="module")
def snn():
    return paper_snn(first_layer_scale=7.0)


@pytest.fixture(scope="module")
def chip_net(snn):
    return discretize_for_speck(snn, input_shape=(5, 16, 16))


def test_precision_constants_come_from_sinabs():
    assert (WEIGHT_BITS, STATE_BITS) == (8, 16)


def test_weights_and_thresholds_are_chip_integers(snn, chip_net):
    convs = [m for m in chip_net if isinstance(m, nn.Conv2d)]
    spiking = [m for m in chip_net if isinstance(m, sl.IAFSqueeze)]
    assert len(convs) == 9 and len(spiking) == 9  # a spiking readout was added for the chip
    assert sum(isinstance(m, sl.SumPool2d) for m in chip_net) == 3
    assert not any(isinstance(m, nn.AvgPool2d) for m in chip_net)
    assert isinstance(chip_net[-1], nn.Flatten)
    for conv in convs:
        w = conv.weight
        assert torch.equal(w, w.round())
        assert w.min() >= -(2 ** (WEIGHT_BITS - 1)) and w.max() <= 2 ** (WEIGHT_BITS - 1) - 1
        assert w.abs().max() >= 64  # the range is used, not just fitted
        assert conv.bias is None
    for layer in spiking:
        for value in (layer.spike_threshold, layer.min_v_mem):
            assert float(value) == round(float(value))
            assert abs(float(value)) <= 2 ** (STATE_BITS - 1) - 1
    assert isinstance(snn[0], nn.Conv2d) and not torch.equal(snn[0].weight, convs[0].weight)


def test_same_as_sinabs_dynapcnn_software_model(snn, chip_net):
    chip, _ = chip_layers(snn, (5, 16, 16), discretize=True)
    frames = binary_states(4).repeat_interleave(4, dim=0)
    sinabs.reset_states(chip.module)
    with torch.no_grad():
        expected = chip.module(frames).flatten(1)
    sinabs.reset_states(chip_net)
    with torch.no_grad():
        got = chip_net(frames)
    sinabs.reset_states(chip_net)
    assert torch.equal(got, expected)


def test_discretised_network_keeps_the_float_networks_function(snn, chip_net):
    states = binary_states(64)
    float_chip, *_ = prepare_chip_network(snn, (5, 16, 16))  # same layout, float parameters

    def layer_spikes(net):
        totals = []
        hooks = [
            m.register_forward_hook(lambda mod, args, out: totals.append(float(out.sum())))
            for m in net
            if isinstance(m, sl.IAFSqueeze)
        ]
        spiking_q_values(net, states)
        for hook in hooks:
            hook.remove()
        return torch.tensor(totals)

    reference, quantised = layer_spikes(float_chip), layer_spikes(chip_net)
    busy = reference > 100  # layers with enough spikes for a ratio to mean something
    assert busy.sum() >= 6
    ratio = quantised[busy] / reference[busy]
    assert ((ratio > 0.9) & (ratio < 1.1)).all(), ratio
    # Q-values on chip are output spike counts; the caller compares them with the ANN's.
    q_chip = spiking_q_values(chip_net, states)
    assert q_chip.shape == (64, 5) and torch.equal(q_chip, q_chip.round()) and (q_chip >= 0).all()
    q_float = spiking_q_values(float_chip, states)
    # a random (not distilled) network's output layer is mostly silent, so a CR (ties are
    # misses) says nothing here; the distilled policy's CR is checked by the pipeline. Here: the
    # chip's output spike counts are the float network's on most states.
    same = (q_chip == q_float).all(-1).float().mean()
    assert same >= 0.75, same
