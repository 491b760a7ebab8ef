"""Quantisation-aware training of an ANN for its converted SNN: spike counts in one ANN pass."""

from __future__ import annotations

import torch
from torch import nn

from sdqn_torchrl.snn.conversion import ann_layers

__all__ = ["spike_count_logits"]


def _spike_rates(value: torch.Tensor, timesteps: int, single_spike: bool) -> torch.Tensor:
    """``floor(T relu(x)) / T``: an IF neuron's rate for a constant input (at most one spike per
    step with ``single_spike``). No gradient: callers add it straight-through."""
    counts = torch.floor(torch.relu(value) * timesteps)
    if single_spike:
        counts = counts.clamp(max=timesteps)
    return counts / timesteps


def spike_count_logits(
    net: nn.Module,
    x: torch.Tensor,
    timesteps: int,
    first_layer_scale: float,
    spike_mode: str = "multi",
) -> torch.Tensor:
    """The ANN's forward pass with every ReLU replaced by the IF neurons' spike-count quantisation.

    The converted SNN (``SpikingQNet.from_ann``: IF neurons, threshold 1, subtractive reset,
    the first layer's weights times ``k``) fed a constant current ``I`` for ``T`` steps emits
    exactly ``floor(T I)`` spikes, so its rates are multiples of ``1/T``. Here each ReLU output
    ``r`` becomes ``floor(T r) / T`` (straight-through gradient: the ReLU's), the input is
    scaled by ``k``, and the output layer is quantised like the SNN's spiking readout; the
    result is returned as spike counts (x T), the logits of hard-label cross-entropy. Deeper
    layers get uneven spike trains in the SNN, so this is the SNN's function up to its
    temporal effects (early spikes, the membrane floor): a cheap proxy (one ANN pass instead
    of T steps) for quantisation-aware distillation, which ``spiking_finetune`` then finishes
    on the real SNN.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> net = PaperQNet(5, 5, bias=False)
        >>> counts = spike_count_logits(net, torch.rand(2, 5, 16, 16).lt(0.1).float(), 4, 7.0)
        >>> counts.shape, bool(counts.detach().frac().eq(0).all())
        (torch.Size([2, 5]), True)
    """
    single = spike_mode == "single"
    h = x * first_layer_scale
    for layer in ann_layers(net):  # the layer walk of the conversion itself
        if isinstance(layer, nn.ReLU):
            r = torch.relu(h)
            h = r + (_spike_rates(r, timesteps, single) - r).detach()  # the ReLU's gradient
        else:
            h = layer(h)
    # the spiking readout: an IF layer after the last weight layer; its gradient passes
    # everywhere (a ReLU's would stop at the negative outputs the teacher's action must raise)
    return (h + (_spike_rates(h, timesteps, single) - h).detach()) * timesteps
