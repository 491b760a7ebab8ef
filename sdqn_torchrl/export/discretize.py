"""Chip-exact quantisation: 8-bit weights and 16-bit thresholds, as sinabs writes them to Speck.

The quantised network is built by sinabs' own Speck backend (``DynapcnnLayer(discretize=True)``,
``discretize_conv_spike_``): average pooling first becomes sum pooling with the next layer's weights
scaled by 1/k^2, then each (conv, IAF) pair shares one scale chosen so that weights fit
[-128, 127] and the threshold / lower bound fit 16 bits, and everything is rounded. The result is a
plain sinabs ``nn.Sequential`` (conv, IAFSqueeze, SumPool2d, ..., Flatten) that runs on the CPU
exactly like the configuration ``DynapcnnNetwork.make_config`` would upload, so its CR against the
ANN can be measured with :func:`~sdqn_torchrl.snn.spiking_q_values` and
:func:`~sdqn_torchrl.snn.conversion_rate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import sinabs.layers as sl
from torch import nn

from sdqn_torchrl.export._sinabs_backend import build_chip_layers, dynapcnn_submodule
from sdqn_torchrl.export.chip_network import prepare_chip_network

__all__ = ["WEIGHT_BITS", "STATE_BITS", "discretize_for_speck"]

_discretize = dynapcnn_submodule("discretize")
#: Speck's weight and neuron-state precision, from sinabs' discretisation module.
WEIGHT_BITS: int = _discretize.DYNAPCNN_WEIGHT_PRECISION_BITS
STATE_BITS: int = _discretize.DYNAPCNN_STATE_PRECISION_BITS


def discretize_for_speck(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    spiking_readout: bool = True,
) -> nn.Sequential:
    """The spiking network with the chip's integer weights and thresholds (a new network).

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or a sinabs ``nn.Sequential`` (a chain of
            conv -> IAF [-> pooling] blocks, bias-free preferred).
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        spiking_readout: append an IAF after a non-spiking output layer, as the chip requires
            (the Q-values become output spike counts).

    Returns:
        ``nn.Sequential`` of Conv2d (integer-valued float weights in [-2^7, 2^7 - 1]), IAFSqueeze
        (integer thresholds, ``|value| < 2^15``), SumPool2d and a final Flatten if ``snn`` had one;
        input ``(B*T, C, H, W)`` like ``snn``.

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> chip_net = discretize_for_speck(seq, input_shape=(5, 16, 16))
        >>> w = chip_net[0].weight
        >>> bool((w == w.round()).all()), int(w.abs().max()) <= 128
        (True, True)
    """
    seq, shape, steps, _ = prepare_chip_network(
        snn, input_shape, num_timesteps=num_timesteps, spiking_readout=spiking_readout
    )
    chip = build_chip_layers(seq, shape, discretize=True, num_timesteps=steps)
    order = sorted(chip.layers)
    if chip.entry_points != {order[0]}:
        raise ValueError(
            f"discretize_for_speck handles chains only; this network enters at layers "
            f"{sorted(chip.entry_points)}. Use sinabs' DynapcnnNetwork for branched networks."
        )
    modules: list[nn.Module] = []
    for position, index in enumerate(order):
        layer = chip.layers[index]
        expected = [order[position + 1]] if position + 1 < len(order) else None
        destinations = chip.destinations[index]
        if (expected is not None and destinations != expected) or (
            expected is None and any(d >= 0 for d in destinations)
        ):
            raise ValueError(
                f"discretize_for_speck handles chains only; layer {index} sends to {destinations}."
            )
        modules += [layer.conv_layer, layer.spk_layer]
        pool = [int(p) for p in layer.pool[0]]
        if pool != [1, 1]:
            modules.append(sl.SumPool2d(kernel_size=tuple(pool), stride=tuple(pool)))
    if any(isinstance(m, nn.Flatten) for m in seq):
        modules.append(nn.Flatten())
    net = nn.Sequential(*modules)
    for module in net.modules():
        if isinstance(module, sl.StatefulLayer):
            module.reset_states()
    return net
