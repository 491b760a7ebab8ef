"""The network as the chip will run it: a deep copy with a spiking readout, and sinabs' chip layers.

Every Speck core is conv -> IAF, so a Q-network whose output layer does not spike gets an IAF
readout (:func:`with_spiking_readout`); the Speck report, the discretisation and the samna
configuration all start from :func:`prepare_chip_network`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import sinabs.layers as sl
import torch
from torch import nn

from sdqn_torchrl.export._sinabs_backend import ChipLayers, build_chip_layers
from sdqn_torchrl.snn.sequence import (
    WEIGHT_LAYERS,
    as_sinabs_sequential,
    infer_input_shape,
    infer_num_timesteps,
    module_device,
)

__all__ = ["chip_layers", "prepare_chip_network", "with_spiking_readout"]


def with_spiking_readout(seq: nn.Sequential) -> tuple[nn.Sequential, bool]:
    """Deep copy of ``seq`` whose last weight layer feeds a spiking layer, as the chip requires.

    A Q-network converted without ``add_spiking_output`` ends in a plain convolution (its summed
    output is the Q-value). Every Speck core is conv -> IAF, so a copy of the last IAF layer is
    appended (after a final ``Flatten``, as ``sinabs.from_model(add_spiking_output=True)`` does); the
    chip's Q-values are then output spike counts.

    Returns:
        ``(copy, appended)``.
    """
    seq = copy.deepcopy(seq)
    modules = list(seq)
    last_weight = max(
        (i for i, m in enumerate(modules) if isinstance(m, WEIGHT_LAYERS)), default=-1
    )
    spiking = [i for i, m in enumerate(modules) if isinstance(m, sl.IAF)]
    if last_weight < 0 or not spiking:
        raise ValueError("The network has no weight layer or no IAF layer; is it a converted SNN?")
    if spiking[-1] > last_weight:
        return seq, False
    template = modules[spiking[-1]]

    def scalar(value):
        if value is None:
            return None
        value = torch.as_tensor(value).detach()
        if value.numel() != 1:
            raise ValueError(
                "Cannot append a spiking readout: the last IAF layer has per-neuron thresholds. "
                "Convert with sinabs.from_model(..., add_spiking_output=True) instead."
            )
        return float(value.reshape(()))

    readout = sl.IAFSqueeze(
        spike_threshold=torch.tensor(scalar(template.spike_threshold)),
        spike_fn=template.spike_fn,
        reset_fn=template.reset_fn,
        surrogate_grad_fn=template.surrogate_grad_fn,
        min_v_mem=scalar(template.min_v_mem),
        num_timesteps=getattr(template, "num_timesteps", None),
        batch_size=getattr(template, "batch_size", None),
    ).to(module_device(seq))
    return nn.Sequential(*modules, readout), True


def prepare_chip_network(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    spiking_readout: bool = True,
) -> tuple[nn.Sequential, tuple[int, int, int], int, list[str]]:
    """Deep copy of ``snn``'s sinabs sequence as the chip will run it, plus its shape and T.

    Returns:
        ``(sequential, input_shape, num_timesteps, notes)``; the notes say what was changed.
    """
    seq = as_sinabs_sequential(snn)
    shape = infer_input_shape(snn, input_shape)
    steps = infer_num_timesteps(snn, num_timesteps)
    notes = []
    if spiking_readout:
        seq, appended = with_spiking_readout(seq)
        if appended:
            notes.append(
                "The output layer had no spiking layer; an IAF readout was appended (every Speck core "
                "is conv -> IAF), so on chip the Q-values are output spike counts."
            )
    else:
        seq = copy.deepcopy(seq)  # sinabs traces and runs it; keep the caller's states intact
    return seq, shape, steps, notes


def chip_layers(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    discretize: bool = False,
    spiking_readout: bool = True,
) -> tuple[ChipLayers, list[str]]:
    """sinabs' chip layers for ``snn`` (built from a deep copy; ``snn`` is not modified).

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or sinabs ``nn.Sequential``.
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        discretize: quantise weights and thresholds like the chip.
        spiking_readout: append an IAF after a non-spiking output layer (the chip needs one).

    Returns:
        ``(chip layers, notes)``.
    """
    seq, shape, steps, notes = prepare_chip_network(
        snn, input_shape, num_timesteps=num_timesteps, spiking_readout=spiking_readout
    )
    return build_chip_layers(seq, shape, discretize=discretize, num_timesteps=steps), notes
