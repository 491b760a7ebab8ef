"""The network as the chip runs it: a spiking readout appended once, the input left untouched."""

from __future__ import annotations

import sinabs.layers as sl
import torch
from export_nets import binary_states, paper_snn

from sdqn_torchrl.export import with_spiking_readout
from sdqn_torchrl.snn import spiking_q_values


def test_spiking_readout_is_appended_once():
    snn = paper_snn(first_layer_scale=7.0)
    chip, appended = with_spiking_readout(snn)
    assert appended and len(chip) == len(snn) + 1 and isinstance(chip[-1], sl.IAFSqueeze)
    assert chip[-1].num_timesteps == 4 and chip[0] is not snn[0]
    again, appended_again = with_spiking_readout(chip)
    assert not appended_again and len(again) == len(chip)
    q = spiking_q_values(chip, binary_states(4))
    assert torch.equal(q, q.round()) and (q >= 0).all()  # spike counts
