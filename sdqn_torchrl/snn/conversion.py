"""ANN-to-SNN conversion: a trained feed-forward ANN becomes a sinabs integrate-and-fire network.

The paper's conversion (section "Robust ANN-to-SNN Conversion and Error Alleviation"): every ReLU
becomes an IF neuron with subtractive reset and threshold 1 (``sinabs.from_model``, ``IAFSqueeze``),
the biases are removed and the first layer's weights are multiplied by ``k`` so that the first
spikes come early. :func:`avgpool_to_sumpool` is the package's one AvgPool -> SumPool rewrite
(NIR and Speck pool by summing). :class:`~sdqn_torchrl.snn.SpikingQNet` wraps the result.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import sinabs
import sinabs.layers as sl
import torch
from sinabs.activation import MembraneSubtract, MultiSpike, SingleSpike
from torch import nn

from sdqn_torchrl.snn.sequence import WEIGHT_LAYERS, as_sinabs_sequential, flatten_sequential, pair

__all__ = ["READOUTS", "SPIKE_MODES", "avgpool_to_sumpool", "convert_ann"]

#: ``spike_mode`` -> sinabs spike function. ``"multi"`` (sinabs' default) emits ``floor(v / V_th)``
#: spikes per step; ``"single"`` at most one, as the chip does per input event.
SPIKE_MODES = {"multi": MultiSpike, "single": SingleSpike}
#: ``"spikes"``: output spike count / T (a spiking output layer, as on the chip); ``"membrane"``:
#: the output layer integrates without firing, value = membrane potential after T steps / T.
READOUTS = ("spikes", "membrane")

_ANN_LAYERS = (nn.Conv2d, nn.ReLU, nn.AvgPool2d, nn.Flatten, nn.Linear)
# Layers that may sit between a pooling and the weight layer that absorbs its 1/k^2.
_TRANSPARENT = (nn.Flatten, nn.Identity, nn.Dropout, sl.SumPool2d)


def check_timesteps(timesteps) -> int:
    """``timesteps`` as an int, or a clear error (T >= 1 time steps per decision)."""
    if isinstance(timesteps, bool) or not isinstance(timesteps, (int, float)):
        raise TypeError(f"timesteps must be an integer >= 1, got {timesteps!r}")
    if timesteps != int(timesteps) or timesteps < 1:
        raise ValueError(
            f"timesteps must be an integer >= 1 (time steps integrated per decision; the paper "
            f"uses 4), got {timesteps!r}"
        )
    return int(timesteps)


def check_positive(name: str, value, hint: str) -> float:
    """``value`` as a float, or a clear error naming ``name`` when it is not finite and > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a positive number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}; {hint}")
    return value


def check_choice(name: str, value, choices: Sequence[str]) -> str:
    """``value`` if it is one of ``choices``, else a clear error listing them."""
    if value not in choices:
        raise ValueError(f"Unknown {name} {value!r}; choose one of {list(choices)}.")
    return value


def event_ndim(layers: Sequence[nn.Module]) -> int:
    """Dimensions of one state: 3 (``C, H, W``) before a Conv2d, 1 before a Linear."""
    first = next((m for m in layers if isinstance(m, WEIGHT_LAYERS)), None)
    if first is None:
        raise ValueError("The network has no Conv2d or Linear layer to convert.")
    return 3 if isinstance(first, nn.Conv2d) else 1


def ann_layers(ann: nn.Module) -> list[nn.Module]:
    """The layer list of a plain feed-forward ANN: an ``nn.Sequential`` or a ``PaperQNet``-like
    module whose only child is the ``nn.Sequential`` ``.net``."""
    if isinstance(ann, nn.Sequential):
        return flatten_sequential(ann)
    children = dict(ann.named_children())
    if isinstance(getattr(ann, "net", None), nn.Sequential) and list(children) == ["net"]:
        return flatten_sequential(ann.net)
    raise TypeError(
        f"SpikingQNet.from_ann converts a plain layer stack: an nn.Sequential or a module whose only "
        f"child is an nn.Sequential `.net` (like PaperQNet). {type(ann).__name__} has children "
        f"{list(children)}; branched heads (e.g. DuelingQNet's value/advantage mean subtraction) "
        "have no IF equivalent. Distil it into a PaperQNet(bias=False) first "
        "(sdqn_torchrl.training.distill)."
    )


def avgpool_to_sumpool(net: nn.Module | Sequence[nn.Module]) -> nn.Sequential:
    """Deep copy with every ``AvgPool2d(k)`` replaced by ``sl.SumPool2d(k)`` and the next weights / k^2.

    ``W (sum / k^2) = (W / k^2) sum`` for the bias-free layer after the pooling, so the network
    function is unchanged (bit-exact when k^2 is a power of two, as in the paper: 2x2 and 4x4).
    ``sinabs.to_nir`` needs this (NIR has sum pooling, no average pooling); Speck pools by summing.
    Works on an ANN's layers (before ``sinabs.from_model``) and on a converted network alike.

    Args:
        net: an ``nn.Sequential`` (nested ones are flattened), a list of layers, a ``SpikingQNet``
            or a ``sinabs.Network``; left unchanged.

    Raises:
        ValueError: an overlapping, padded, ``ceil_mode`` or ``divisor_override`` pooling (no exact
            sum form), or a nonlinearity (or nothing) between a pooling and the next weight layer.

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> summed = avgpool_to_sumpool(seq)
        >>> sum(isinstance(m, torch.nn.AvgPool2d) for m in summed)
        0
    """
    layers = flatten_sequential(nn.Sequential(*net)) if isinstance(net, Sequence) else None
    if layers is None:
        layers = list(as_sinabs_sequential(net))
    modules = [copy.deepcopy(m) for m in layers]
    pending: int | None = None  # the product of the pending kernels' k^2
    pending_name = ""
    for i, module in enumerate(modules):
        if isinstance(module, nn.AvgPool2d):
            kernel = pair(module.kernel_size)
            stride = pair(module.stride if module.stride is not None else module.kernel_size)
            if (
                stride != kernel
                or pair(module.padding) != (0, 0)
                or module.ceil_mode
                or module.divisor_override is not None
            ):
                raise ValueError(
                    f"AvgPool2d at layer {i} (kernel {kernel}, stride {stride}, padding "
                    f"{module.padding}, ceil_mode {module.ceil_mode}) has no exact sum-pooling form; "
                    "only non-overlapping unpadded pooling (stride = kernel) does. Keep AvgPool2d "
                    "(SpikingQNet.from_ann(..., sum_pool=False)) or change the pooling."
                )
            modules[i] = sl.SumPool2d(kernel_size=kernel, stride=kernel)
            pending = (pending or 1) * kernel[0] * kernel[1]
            pending_name = f"AvgPool2d at layer {i}"
        elif isinstance(module, WEIGHT_LAYERS) and pending is not None:
            with torch.no_grad():
                module.weight.div_(pending)  # one correctly rounded division
            pending = None
        elif pending is not None and not isinstance(module, _TRANSPARENT):
            raise ValueError(
                f"{pending_name} is followed by {type(module).__name__} before the next weight "
                "layer; its 1/k^2 cannot be moved into the weights exactly (keep AvgPool2d: "
                "SpikingQNet.from_ann(..., sum_pool=False))."
            )
    if pending is not None:
        raise ValueError(
            f"{pending_name} is not followed by a weight layer to absorb its 1/k^2 (keep "
            "AvgPool2d: SpikingQNet.from_ann(..., sum_pool=False))."
        )
    return nn.Sequential(*modules)


def convert_ann(
    ann: nn.Module,
    timesteps: int = 4,
    first_layer_scale: float = 1.0,
    spike_mode: str = "multi",
    readout: str = "spikes",
    drop_bias: bool = False,
    threshold: float = 1.0,
    *,
    min_v_mem: float | None = -1.0,
    sum_pool: bool = True,
) -> nn.Sequential:
    """The sinabs IF network of a trained ANN (the ANN is left untouched).

    :meth:`SpikingQNet.from_ann <sdqn_torchrl.snn.SpikingQNet.from_ann>` documents the arguments
    and wraps the result; call that unless you need the bare ``nn.Sequential``.

    Returns:
        ``sinabs.from_model(...).spiking_model``: Conv2d / Linear / IAFSqueeze / SumPool2d /
        Flatten layers taking ``(B*T, *event)`` frames.

    Examples:
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = convert_ann(PaperQNet(5, 5, bias=False), timesteps=4, first_layer_scale=7.0)
        >>> type(seq[-2]).__name__  # the spiking output layer before the final Flatten
        'IAFSqueeze'
    """
    timesteps = check_timesteps(timesteps)
    first_layer_scale = check_positive(
        "first_layer_scale",
        first_layer_scale,
        "k scales the first layer's weights (the paper uses 1, 3, 5, 7).",
    )
    threshold = check_positive("threshold", threshold, "the paper's IF threshold is 1.")
    spike_fn = SPIKE_MODES[check_choice("spike_mode", spike_mode, list(SPIKE_MODES))]
    check_choice("readout", readout, READOUTS)
    if min_v_mem is not None:
        min_v_mem = float(min_v_mem)

    layers = ann_layers(ann)
    for i, layer in enumerate(layers):
        # sinabs replaces exactly nn.ReLU (type match), so ReLU subclasses would survive.
        ok = type(layer) is nn.ReLU or (
            isinstance(layer, _ANN_LAYERS) and not isinstance(layer, nn.ReLU)
        )
        if not ok:
            raise TypeError(
                f"Layer {i} of {type(ann).__name__} is {type(layer).__name__}; only Conv2d, "
                "ReLU, AvgPool2d, Flatten and Linear convert to IF neurons (no BatchNorm, "
                "MaxPool, other activations). Fold or remove it, or distil into a PaperQNet."
            )
    event_ndim(layers)  # raises if there is no weight layer
    biased = [
        (i, float(m.bias.detach().abs().max()))
        for i, m in enumerate(layers)
        if isinstance(m, WEIGHT_LAYERS) and m.bias is not None and bool(m.bias.detach().any())
    ]
    if biased and not drop_bias:
        where = ", ".join(f"layer {i} (max |b| = {b:.3g})" for i, b in biased)
        raise ValueError(
            f"The ANN has non-zero biases: {where}. The SNN is bias-free (on Speck a bias is a "
            "constant current that costs synchronisation and power, so the paper removes them). "
            "Pass drop_bias=True to discard them: that changes the function, so the SNN's "
            "argmax may disagree with the ANN's (lower conversion rate). Better: distil a "
            "bias-free student first (sdqn_torchrl.training.distill(teacher, observations)) "
            "and convert the student."
        )

    layers = [copy.deepcopy(m) for m in layers]
    with torch.no_grad():
        for layer in layers:
            if isinstance(layer, WEIGHT_LAYERS) and layer.bias is not None:
                layer.bias = None
        first = next(m for m in layers if isinstance(m, WEIGHT_LAYERS))
        first.weight.mul_(first_layer_scale)
    if sum_pool:
        layers = list(avgpool_to_sumpool(layers))
    if readout == "spikes":
        last = max(i for i, m in enumerate(layers) if not isinstance(m, nn.Flatten))
        if type(layers[last]) is not nn.ReLU:
            # A placeholder that from_model turns into the output IF layer; placed before the
            # trailing Flatten so every weight layer feeds a spiking layer, as Speck's cores do.
            layers.insert(last + 1, nn.ReLU())
    return sinabs.from_model(
        nn.Sequential(*layers),
        num_timesteps=timesteps,
        spike_threshold=torch.tensor(threshold),
        spike_fn=spike_fn,
        reset_fn=MembraneSubtract(),
        min_v_mem=min_v_mem,
    ).spiking_model
