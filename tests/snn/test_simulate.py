"""Per-action values of any sinabs network: output summed over a decision's T steps."""

from __future__ import annotations

import pytest
import sinabs
import torch
from snn_nets import binary_states as bool_states
from snn_nets import dyadic_

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, infer_input_shape, spiking_q_values
from tests.export.export_nets import binary_states, paper_snn


@pytest.fixture(scope="module")
def snn():
    return paper_snn(first_layer_scale=7.0)


def test_q_values_sum_outputs_over_time_with_fresh_states(snn):
    states = binary_states(6)
    q = spiking_q_values(snn, states.reshape(2, 3, 5, 16, 16), batch_size=4)
    assert q.shape == (2, 3, 5)
    frames = states.repeat_interleave(4, dim=0)
    sinabs.reset_states(snn)
    with torch.no_grad():
        manual = snn(frames).reshape(6, 4, -1).sum(1)
    sinabs.reset_states(snn)
    # (batched convolutions may round differently: compare to float tolerance)
    torch.testing.assert_close(q.reshape(6, 5), manual)
    # decisions are independent: the same state gives the same Q-values in any batch
    torch.testing.assert_close(spiking_q_values(snn, states[2:3]), manual[2:3])


def test_works_with_export_helpers():
    # the export code reads .spiking_net / .timesteps and sums the output over time

    torch.manual_seed(7)
    snn = SpikingQNet.from_ann(dyadic_(PaperQNet(5, 5, bias=False)), first_layer_scale=7.0)
    states = bool_states(12)
    assert infer_input_shape(snn) == (5, 16, 16)
    assert torch.equal(spiking_q_values(snn, states), snn(states) * snn.timesteps)
