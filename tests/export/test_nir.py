"""NIR export: AvgPool -> SumPool, shapes set, file written, read back and rebuilt bit-exactly."""

from __future__ import annotations

import nir
import numpy as np
import pytest
import torch
from export_nets import binary_states, paper_ann, paper_snn

from sdqn_torchrl.export import (
    check_nir_roundtrip,
    export_nir,
    load_nir,
    to_nir_graph,
)
from sdqn_torchrl.snn import spiking_q_values


@pytest.fixture(scope="module")
def snn():
    return paper_snn(first_layer_scale=7.0)


def test_graph_has_sum_pooling_and_conv_input_shapes(snn):
    graph, exported = to_nir_graph(snn, (5, 16, 16))
    types = [type(n).__name__ for n in graph.nodes.values()]
    assert types.count("Conv2d") == 9 and types.count("IF") == 8 and types.count("SumPool2d") == 3
    assert "AvgPool2d" not in types
    assert np.array_equal(graph.nodes["0"].input_shape, [16, 16])
    assert np.array_equal(graph.nodes["7"].input_shape, [8, 8])  # after the first 2x2 pooling
    assert np.array_equal(graph.nodes["17"].input_shape, [1, 1])
    assert np.array_equal(graph.nodes["output"].input_type["input"], [5])
    assert len(exported) == len(snn)


def test_export_round_trip_is_exact(snn, tmp_path):
    path = tmp_path / "policy" / "sdqn.nir"
    report = export_nir(snn, path, (5, 16, 16), num_test_inputs=16)
    assert path.is_file() and report.path == str(path)
    assert report.exact and report.exact_vs_source
    assert report.max_abs_diff_roundtrip == 0.0 and report.max_abs_diff_vs_source == 0.0
    assert report.action_agreement == 1.0
    assert report.node_types["SumPool2d"] == 3 and report.num_test_inputs == 16
    assert "exact round trip" in report.to_markdown()
    assert isinstance(nir.read(str(path)), nir.NIRGraph)
    # the rebuilt network decides like the source on other (denser) binary states too
    rebuilt = load_nir(path, num_timesteps=4)
    states = binary_states(8, density=0.2, seed=3)
    assert torch.equal(spiking_q_values(rebuilt, states), spiking_q_values(snn, states))


def test_spiking_readout_and_given_states(tmp_path):
    snn = paper_snn(first_layer_scale=3.0, spiking_output=True)
    path = tmp_path / "spiking_out.nir"
    export_nir(snn, path, (5, 16, 16), check=False)
    report = check_nir_roundtrip(snn, path, (5, 16, 16), states=binary_states(4, seed=5))
    assert report.exact and report.node_types["IF"] == 9 and report.num_test_inputs == 4


def test_non_power_of_two_pooling_still_round_trips(tmp_path):
    # a 12x12 grid: last pooling 3x3, so 1/9 is not exact in floating point, the file still is
    snn = paper_snn(paper_ann(grid_shape=(12, 12)), first_layer_scale=5.0)
    report = export_nir(snn, tmp_path / "grid12.nir", (5, 12, 12), num_test_inputs=8)
    assert report.exact
    assert report.max_abs_diff_vs_source < 1e-3
