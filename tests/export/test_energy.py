"""Energy report: MAC count, synops/spikes per decision, labelled estimates, paper table apart."""

from __future__ import annotations

import json

import pytest
import sinabs
import torch
import torch.nn.functional as F
from export_nets import FakeSpikingQNet, binary_states, paper_ann, paper_snn

from sdqn_torchrl.export import (
    ENERGY_CONSTANTS,
    PAPER_TABLE_III,
    count_macs,
    energy_report,
    energy_table,
)
from sdqn_torchrl.modules.qnet import PaperQNet


@pytest.fixture(scope="module")
def nets():
    ann = paper_ann()
    return ann, paper_snn(ann, first_layer_scale=5.0)


@pytest.fixture(scope="module")
def report(nets):
    ann, snn = nets
    return energy_report(
        ann,
        snn,
        binary_states(24),
        label="1 AGV, k=5",
        batch_size=16,  # two chunks of different sizes
        latency_batch_sizes=(1, 4),
        latency_budget_s=0.02,
    )


def test_mac_count_of_the_paper_network():
    macs = count_macs(PaperQNet(5, 5), (5, 16, 16))
    assert sum(macs.values()) == 8_645_120  # ~8.65 M, as in the field notes
    assert macs["net.0"] == 5 * 32 * 9 * 16 * 16 and macs["net.19"] == 512 * 5
    assert sum(count_macs(PaperQNet(5, 4), (5, 16, 16)).values()) == 8_645_120 - 512


def test_counts_per_decision(nets, report):
    ann, snn = nets
    states = binary_states(24)
    assert report.ann_macs == 8_645_120 and report.num_states == 24 and report.num_timesteps == 4
    assert report.spike_fn == "MultiSpike"
    assert report.input_events == pytest.approx(float(states.sum()) * 4 / 24)
    # first layer: every input event reaches its 3x3x32 neighbourhood (fewer at the borders)
    fanout = F.conv_transpose2d(torch.ones(1, 32, 16, 16), torch.ones(32, 5, 3, 3), padding=1)
    expected = float((states * fanout).sum()) * 4 / 24
    assert report.snn_synops_per_layer["0"] == pytest.approx(expected, rel=1e-5)
    assert len(report.snn_synops_per_layer) == 9 and len(report.snn_spikes_per_layer) == 8
    assert report.snn_synops == pytest.approx(sum(report.snn_synops_per_layer.values()))
    assert report.snn_spikes > report.input_events > 0
    assert not hasattr(snn[0], "synops")  # the analyzer ran on a copy
    # after a pooling, every spike counts once with its full fan-out (sum pooling, as on chip),
    # not 1/k^2 of it as the AvgPool input of the next conv would suggest
    spikes = {}
    hook = snn[5].register_forward_hook(lambda m, a, out: spikes.__setitem__("5", out.detach()))
    sinabs.reset_states(snn)
    with torch.no_grad():
        snn(states.repeat_interleave(4, dim=0))
    sinabs.reset_states(snn)
    hook.remove()
    pooled = F.avg_pool2d(spikes["5"], 2) * 4
    fanout7 = F.conv_transpose2d(torch.ones(1, 64, 8, 8), torch.ones(64, 32, 3, 3), padding=1)
    expected7 = float((pooled * fanout7).sum()) / 24
    assert report.snn_synops_per_layer["7"] == pytest.approx(expected7, rel=1e-4)


def test_estimates_are_counts_times_labelled_constants(report):
    rows = {row["model"]: row for row in report.estimates()}
    assert rows["ANN"]["estimated_uJ"] == pytest.approx(8_645_120 * 4.6e-6)
    assert rows["SNN"]["estimated_uJ"] == pytest.approx(report.snn_synops * 0.9e-6)
    assert rows["SNN on Loihi"]["estimated_uJ"] == pytest.approx(report.snn_synops * 23.6e-6)
    # no per-synop energy is published for Speck: no Speck estimate, no uncited constant
    assert "SNN on Speck" not in rows
    assert all("Speck" not in c.name for c in ENERGY_CONSTANTS.values())
    assert "10-20" not in report.to_markdown()
    assert ENERGY_CONSTANTS["fp32_mac_45nm"].picojoules == 4.6
    assert "Horowitz" in ENERGY_CONSTANTS["fp32_mac_45nm"].source


def test_latency_is_measured_per_model_and_batch(report):
    assert set(report.latency_ms) == {"ann", "snn"}
    assert all(set(per) == {1, 4} and min(per.values()) > 0 for per in report.latency_ms.values())


def test_markdown_keeps_estimates_and_paper_measurements_apart(report):
    text = report.to_markdown()
    assert "ESTIMATES from operation counts, not measurements" in text
    assert "| model | basis | estimated energy (uJ) |" in text
    assert "Horowitz" in text and "Davies" in text and "Yao" in text
    estimates, paper = text.split("Paper, Table III, as published")
    assert "MEASURED on hardware" in paper and "(mJ)" in paper and "mJ" not in estimates
    assert "188.47" in paper and "0.00089" in paper and "188.47" not in estimates
    assert PAPER_TABLE_III[1]["snn_speck"] == (0.89e-3, 0.061)
    data = json.loads(json.dumps(report.to_dict()))
    assert data["latency_ms"]["ann"].keys() == {"1", "4"} and "ESTIMATES" in data["label_note"]


def test_table_for_several_policies(nets, report):
    ann, snn = nets
    other = energy_report(
        ann, FakeSpikingQNet(snn), binary_states(4, seed=1), label="other", latency_batch_sizes=()
    )
    table = energy_table([report, other])
    rows = [
        line
        for line in table.splitlines()
        if line.startswith("| 1 AGV") or line.startswith("| other")
    ]
    assert len(rows) == 2 and "8.65 M" in rows[0]
    assert "est. (uJ)" in table and "ESTIMATES" in table
