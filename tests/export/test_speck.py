"""Speck report: the paper's network fits (layer i on core i), wider / odd variants fail clearly."""

from __future__ import annotations

import json
import sys

import pytest
import sinabs
import torch
from export_nets import FakeSpikingQNet, paper_ann, paper_snn
from torch import nn

from sdqn_torchrl.export import speck_report


@pytest.fixture(scope="module")
def paper_report():
    return speck_report(paper_snn(), input_shape=(5, 16, 16))


def test_core_limits_come_from_sinabs(paper_report):
    assert [c.kernel_memory // 1024 for c in paper_report.cores] == [
        16,
        16,
        16,
        32,
        32,
        64,
        64,
        16,
        16,
    ]
    assert [c.neuron_memory // 1024 for c in paper_report.cores] == [
        64,
        64,
        64,
        32,
        32,
        16,
        16,
        16,
        16,
    ]


def test_paper_network_fits_layer_i_on_core_i(paper_report):
    report = paper_report
    assert report.passed and report.verdict == "PASS" and not report.errors
    assert report.mapping == {i: i for i in range(9)}
    assert [layer.kernel_memory / 1024 for layer in report.layers] == [
        2.5,
        16,
        16,
        32,
        32,
        64,
        64,
        16,
        4,
    ]
    assert [layer.neuron_memory / 1024 for layer in report.layers][:7] == [8, 8, 8, 4, 2, 2, 0.5]
    # the 128-channel layers only fit the two 64 Ki kernel-memory cores
    assert report.layers[5].candidate_cores == [5, 6] == report.layers[6].candidate_cores
    assert [layer.pooling for layer in report.layers] == [
        [1],
        [1],
        [2],
        [1],
        [2],
        [1],
        [4],
        [1],
        [1],
    ]
    assert any("readout was appended" in note for note in report.notes)
    markdown = report.to_markdown()
    assert "**PASS** (9 layers on 9 cores)" in markdown
    assert "| 6 | 12 | Conv2d 32->128 3x3 | 32x4x4 | 128x4x4 |" in markdown
    assert json.loads(json.dumps(report.to_dict()))["verdict"] == "PASS"


def test_wrapper_with_spiking_output_needs_no_readout():
    wrapped = FakeSpikingQNet(paper_snn(spiking_output=True))
    report = speck_report(wrapped)  # shape from in_channels/grid_shape, T from .timesteps
    assert report.passed and report.notes == []


def test_widened_layer6_fails_naming_layer_and_core_limit():
    report = speck_report(paper_snn(paper_ann(widen_layer6=256)), input_shape=(5, 16, 16))
    assert not report.passed and report.verdict == "FAIL" and report.mapping is None
    layer6 = next(e for e in report.errors if e.startswith("Layer 6 "))
    assert "Conv2d 32->256 3x3" in layer6
    assert (
        "kernel memory 128 Ki exceeds the largest core kernel memory (64 Ki, cores 5,6)" in layer6
    )
    assert "reduce its output channels from 256 to at most 128" in layer6
    layer7 = next(e for e in report.errors if e.startswith("Layer 7 "))
    assert "input channels (the previous layer's output channels) from 256 to at most 128" in layer7
    assert report.layers[5].candidate_cores == [] and not report.layers[5].ok
    assert "**FAIL**" in report.to_markdown() and "Layer 6 (" in report.to_markdown()


def test_too_many_large_layers_compete_for_cores():
    ann = paper_ann()
    # layers 4 and 5 at 128 channels also need the 64 Ki cores that layers 6 and 7 use
    ann.net[7] = nn.Conv2d(32, 128, 3, padding=1, bias=False)
    ann.net[9] = nn.Conv2d(128, 32, 3, padding=1, bias=False)
    report = speck_report(paper_snn(ann), input_shape=(5, 16, 16))
    assert not report.passed
    assert all(layer.candidate_cores for layer in report.layers)
    errors = [e for e in report.errors if "all are taken" in e]
    assert len(errors) == 2  # four layers need the two 64 Ki kernel-memory cores
    assert all("fits cores 5,6" in e and "core 5 by layer" in e for e in errors)


def test_unsupported_pooling_is_named():
    # a 20x20 grid makes the last pooling 5x5; Speck sum-pools by 1, 2 or 4 only
    report = speck_report(paper_snn(paper_ann(grid_shape=(20, 20))), input_shape=(5, 20, 20))
    assert not report.passed
    (error,) = [e for e in report.errors if "sum pooling" in e]
    assert error.startswith("Layer 7 ") and "5x5" in error


@pytest.mark.parametrize(
    "conv, input_hw, expected",
    [
        (dict(kernel_size=3, stride=(3, 1)), 9, "stride (3, 1) is not in {1, 2, 4, 8}"),
        (dict(kernel_size=17, padding=8), 20, "Kernel size is limited to, at most, 16x16"),
        (dict(kernel_size=3, padding=1), 130, "input 130x130 exceeds the core input limit 128x128"),
    ],
)
def test_per_layer_limits(conv, input_hw, expected):
    ann = nn.Sequential(nn.Conv2d(2, 4, bias=False, **conv), nn.ReLU(), nn.Flatten())
    seq = sinabs.from_model(ann, num_timesteps=2).spiking_model
    report = speck_report(seq, (2, input_hw, input_hw))
    assert not report.passed
    assert any(e.startswith("Layer 1 (Conv2d 2->4") and expected in e for e in report.errors)


def test_bias_is_a_warning_not_a_failure():
    torch.manual_seed(0)
    from sdqn_torchrl.modules.qnet import PaperQNet

    ann = PaperQNet(5, 5, bias=True)
    with torch.no_grad():
        for m in ann.modules():
            if isinstance(m, nn.Conv2d):
                m.bias.fill_(0.01)
    report = speck_report(paper_snn(ann), input_shape=(5, 16, 16))
    assert report.passed
    assert len(report.warnings) == 9 and "leak" in report.warnings[0]


def test_report_leaves_the_network_alone_and_never_touches_samna():
    snn = paper_snn()
    before = {k: v.clone() for k, v in snn.state_dict().items()}
    modules_before = set(sys.modules)
    speck_report(snn, input_shape=(5, 16, 16))
    assert all(torch.equal(before[k], v) for k, v in snn.state_dict().items())
    new = set(sys.modules) - modules_before
    assert "samna" not in sys.modules
    assert not any(m.startswith("samna") or m.endswith("dynapcnn_network") for m in new)
    assert "sinabs.backend.dynapcnn" not in sys.modules  # the package __init__ never ran
