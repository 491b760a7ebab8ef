"""The sinabs layer sequence inside any spiking network, its time steps and input shape."""

from __future__ import annotations

import pytest
import sinabs
import sinabs.layers as sl
from torch import nn

from sdqn_torchrl.snn import as_sinabs_sequential, infer_input_shape, infer_num_timesteps
from tests.export.export_nets import FakeSpikingQNet, paper_ann, paper_snn


@pytest.fixture(scope="module")
def snn():
    return paper_snn(first_layer_scale=7.0)


def test_unwraps_wrapper_network_and_sequential(snn):
    assert len(as_sinabs_sequential(snn)) == len(snn)
    assert as_sinabs_sequential(FakeSpikingQNet(snn))[0] is snn[0]
    network = sinabs.from_model(paper_ann().net, num_timesteps=4)
    assert isinstance(as_sinabs_sequential(network)[1], sl.IAFSqueeze)
    nested = nn.Sequential(nn.Sequential(*snn[:3]), *snn[3:])
    assert len(as_sinabs_sequential(nested)) == len(snn)
    with pytest.raises(TypeError, match="sinabs.from_model"):
        as_sinabs_sequential(nn.Linear(2, 2))


def test_timesteps_and_input_shape(snn):
    assert infer_num_timesteps(snn) == 4
    assert infer_num_timesteps(FakeSpikingQNet(snn, timesteps=4)) == 4
    with pytest.raises(ValueError, match="num_timesteps=8"):
        infer_num_timesteps(snn, 8)
    batch_built = sinabs.from_model(paper_ann().net, batch_size=2).spiking_model
    with pytest.raises(ValueError, match="num_timesteps=T"):
        infer_num_timesteps(batch_built)
    assert infer_input_shape(FakeSpikingQNet(snn)) == (5, 16, 16)
    assert infer_input_shape(snn, (5, 16, 16)) == (5, 16, 16)
    with pytest.raises(ValueError, match="input_shape"):
        infer_input_shape(snn)
