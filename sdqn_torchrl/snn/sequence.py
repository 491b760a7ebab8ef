"""The sinabs layer sequence inside a converted network, its time steps and its input shape.

Every function of :mod:`sdqn_torchrl.snn` and :mod:`sdqn_torchrl.export` that takes "a spiking
network" accepts a :class:`~sdqn_torchrl.snn.SpikingQNet` (its sinabs network is
``.spiking_net``), a ``sinabs.Network`` (``.spiking_model``) or a plain sinabs ``nn.Sequential`` of
Conv2d / IAFSqueeze / pooling layers built with ``num_timesteps=T``, whose input is
``(B*T, C, H, W)``. The helpers here turn any of them into one flat ``nn.Sequential`` and read T and
the state shape from it.
"""

from __future__ import annotations

from collections.abc import Sequence

import sinabs
import sinabs.layers as sl
import torch
from torch import nn

__all__ = ["WEIGHT_LAYERS", "as_sinabs_sequential", "infer_input_shape", "infer_num_timesteps"]

#: The layers that carry synaptic weights (the ones the conversion scales and the chip stores).
WEIGHT_LAYERS = (nn.Conv2d, nn.Linear)


def flatten_sequential(module: nn.Module) -> list[nn.Module]:
    """The leaf modules of nested ``nn.Sequential`` containers, in order (``module`` itself if it
    is not a container).

    Examples:
        >>> from torch import nn
        >>> len(flatten_sequential(nn.Sequential(nn.ReLU(), nn.Sequential(nn.ReLU(), nn.ReLU()))))
        3
    """
    if isinstance(module, nn.Sequential):
        return [leaf for child in module.children() for leaf in flatten_sequential(child)]
    return [module]


def pair(value) -> tuple[int, int]:
    """A kernel size / stride / padding as ``(height, width)``.

    Examples:
        >>> pair(2), pair((3, 1))
        ((2, 2), (3, 1))
    """
    if isinstance(value, (tuple, list)):
        return (int(value[0]), int(value[-1]))
    return (int(value), int(value))


def module_device(module: nn.Module) -> torch.device:
    """The device of ``module``'s first parameter (CPU for a module without parameters)."""
    return next((p.device for p in module.parameters()), torch.device("cpu"))


def as_sinabs_sequential(snn: nn.Module) -> nn.Sequential:
    """The sinabs layer sequence inside ``snn`` (nested ``nn.Sequential`` are flattened).

    Args:
        snn: a ``SpikingQNet`` (``.spiking_net``), a ``sinabs.Network`` or an ``nn.Sequential``.

    Returns:
        An ``nn.Sequential`` sharing the modules of ``snn`` (no copy).

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> len(as_sinabs_sequential(seq))
        21
    """
    net = getattr(snn, "spiking_net", snn)
    if isinstance(net, sinabs.Network):
        net = net.spiking_model
    if not isinstance(net, nn.Sequential):
        raise TypeError(
            f"Expected a SpikingQNet, a sinabs.Network or an nn.Sequential of sinabs layers, got "
            f"{type(net).__name__}. Build one with sinabs.from_model(ann.net, num_timesteps=T)."
        )
    return nn.Sequential(*flatten_sequential(net))


def infer_num_timesteps(snn: nn.Module, num_timesteps: int | None = None) -> int:
    """Time steps per decision: ``num_timesteps`` if given, else ``snn.timesteps`` / the layers'.

    Args:
        snn: a spiking network (see the module docstring).
        num_timesteps: T, if the caller knows it (checked against the layers).

    Raises:
        ValueError: when the squeeze layers were built with ``batch_size`` instead of
            ``num_timesteps`` (they could not run other batch sizes) or disagree.

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> infer_num_timesteps(sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4))
        4
    """
    if num_timesteps is None:
        for attr in ("timesteps", "num_timesteps"):
            value = getattr(snn, attr, None)
            if isinstance(value, int) and value > 0:
                num_timesteps = value
                break
    layer_steps = {int(m.num_timesteps) for m in snn.modules() if isinstance(m, sl.SqueezeMixin)}
    if num_timesteps is None:
        if len(layer_steps) != 1 or min(layer_steps) < 1:
            raise ValueError(
                f"Cannot tell the number of time steps: the network's squeeze layers have "
                f"num_timesteps={sorted(layer_steps)}. Build it with sinabs.from_model(..., "
                "num_timesteps=T) or pass num_timesteps=T."
            )
        num_timesteps = layer_steps.pop()
    elif layer_steps and layer_steps != {num_timesteps}:
        raise ValueError(
            f"num_timesteps={num_timesteps} but the network's squeeze layers have num_timesteps="
            f"{sorted(layer_steps)}; rebuild it with sinabs.from_model(..., num_timesteps={num_timesteps})."
        )
    return int(num_timesteps)


def infer_input_shape(
    snn: nn.Module, input_shape: Sequence[int] | None = None
) -> tuple[int, int, int]:
    """``(C, H, W)`` of one state: ``input_shape`` if given, else from ``snn``'s attributes.

    Looks for ``input_shape``, or ``in_channels`` + ``grid_shape`` (as on ``PaperQNet``), on ``snn``.

    Examples:
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> infer_input_shape(PaperQNet(5, 5, grid_shape=(16, 16)))
        (5, 16, 16)
    """
    if input_shape is None:
        input_shape = getattr(snn, "input_shape", None)
    if input_shape is None and hasattr(snn, "in_channels") and hasattr(snn, "grid_shape"):
        input_shape = (snn.in_channels, *snn.grid_shape)
    if input_shape is None or len(tuple(input_shape)) != 3:
        raise ValueError(
            f"Need the state shape (C, H, W), got {input_shape!r}; pass input_shape=(5, 16, 16) for "
            "the paper's 5 planes on the 16x16 grid."
        )
    return tuple(int(s) for s in input_shape)
