"""Running and reshaping converted spiking Q-networks for export: Q-values, CR, chip-ready layouts.

The export functions accept a ``SpikingQNet`` (its sinabs network is ``.spiking_net``), a
``sinabs.Network`` (``.spiking_model``) or a plain sinabs ``nn.Sequential`` of Conv2d / IAFSqueeze /
pooling layers built with ``num_timesteps=T``, whose input is ``(B*T, C, H, W)``. A decision
presents the binary state at each of the T time steps (the planes are already spikes) and reads
the Q-values as the output summed over time (spike counts for a spiking readout).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import sinabs
import sinabs.layers as sl
import torch
from torch import nn

__all__ = [
    "as_sinabs_sequential",
    "avgpool_to_sumpool",
    "conversion_rate",
    "infer_input_shape",
    "infer_num_timesteps",
    "spiking_q_values",
    "tied_fraction",
    "with_spiking_readout",
]

_WEIGHT_LAYERS = (nn.Conv2d, nn.Linear)


def _flatten_sequential(module: nn.Module) -> list[nn.Module]:
    if isinstance(module, nn.Sequential):
        return [leaf for child in module.children() for leaf in _flatten_sequential(child)]
    return [module]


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
    return nn.Sequential(*_flatten_sequential(net))


def infer_num_timesteps(snn: nn.Module, num_timesteps: int | None = None) -> int:
    """Time steps per decision: ``num_timesteps`` if given, else ``snn.timesteps`` / the layers'.

    Raises:
        ValueError: when the squeeze layers were built with ``batch_size`` instead of
            ``num_timesteps`` (they could not run other batch sizes) or disagree.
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
        (i for i, m in enumerate(modules) if isinstance(m, _WEIGHT_LAYERS)), default=-1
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
    ).to(_module_device(seq))
    return nn.Sequential(*modules, readout), True


def avgpool_to_sumpool(seq: nn.Sequential) -> nn.Sequential:
    """Deep copy with every ``AvgPool2d`` replaced by ``sl.SumPool2d`` and the next weights / k^2.

    ``W (sum / k^2) = (W / k^2) sum`` for the bias-free layer after the pooling, so the network
    function is unchanged (bit-exact when k^2 is a power of two, as in the paper: 2x2 and 4x4).
    ``sinabs.to_nir`` needs this (NIR has sum pooling, no average pooling); Speck pools by summing.

    Raises:
        ValueError: when a nonlinearity (or nothing) sits between a pooling and the next weight layer.

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> summed = avgpool_to_sumpool(seq)
        >>> sum(isinstance(m, torch.nn.AvgPool2d) for m in summed)
        0
    """
    modules = [copy.deepcopy(m) for m in as_sinabs_sequential(seq)]
    pending: float | None = None
    pending_name = ""
    for i, module in enumerate(modules):
        if isinstance(module, nn.AvgPool2d):
            kernel = _pair(module.kernel_size)
            stride = _pair(module.stride if module.stride is not None else module.kernel_size)
            if stride != kernel or _pair(module.padding) != (0, 0):
                raise ValueError(
                    f"AvgPool2d at position {i} has kernel {kernel}, stride {stride}, padding "
                    f"{module.padding}; only non-overlapping, unpadded pooling (stride = kernel) has an "
                    "exact sum-pooling equivalent."
                )
            modules[i] = sl.SumPool2d(kernel_size=kernel, stride=kernel)
            pending = (pending or 1.0) / (kernel[0] * kernel[1])
            pending_name = f"AvgPool2d at position {i}"
        elif isinstance(module, _WEIGHT_LAYERS) and pending is not None:
            with torch.no_grad():
                module.weight.mul_(pending)
            pending = None
        elif pending is not None and not isinstance(
            module, (nn.Flatten, nn.Identity, nn.Dropout, sl.SumPool2d)
        ):
            raise ValueError(
                f"{pending_name} is followed by {type(module).__name__} before the next weight layer; "
                "its 1/k^2 cannot be moved into the weights exactly."
            )
    if pending is not None:
        raise ValueError(f"{pending_name} is not followed by a weight layer to absorb its 1/k^2.")
    return nn.Sequential(*modules)


def _pair(value) -> tuple[int, int]:
    if isinstance(value, (tuple, list)):
        return (int(value[0]), int(value[-1]))
    return (int(value), int(value))


def _module_device(module: nn.Module) -> torch.device:
    return next((p.device for p in module.parameters()), torch.device("cpu"))


def run_frames(module: nn.Module, frames: torch.Tensor) -> torch.Tensor:
    """One forward pass of fresh states over ``(B*T, C, H, W)`` frames; ``(B*T, A)`` output."""
    sinabs.reset_states(module)
    out = module(frames)
    if isinstance(out, tuple):  # nirtorch's GraphExecutor returns (output, state)
        out = out[0]
    sinabs.reset_states(module)
    return out.reshape(out.shape[0], -1)


def spiking_q_values(
    snn: nn.Module,
    states: torch.Tensor,
    *,
    num_timesteps: int | None = None,
    batch_size: int = 512,
) -> torch.Tensor:
    """Q-values of a spiking network: output summed over the T time steps of each decision.

    Each state is presented at every time step; neuron states are reset before every batch, so
    decisions are independent (``sinabs.reset_states``).

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or any sinabs module taking ``(B*T, C, H, W)``.
        states: ``[..., C, H, W]`` (bool/int/float).
        num_timesteps: T; inferred from the network when omitted.
        batch_size: decisions per forward pass.

    Returns:
        ``[..., A]`` float tensor (spike counts for a spiking readout; ties are possible).

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> spiking_q_values(seq, torch.zeros(3, 2, 5, 16, 16)).shape
        torch.Size([3, 2, 5])
    """
    net = getattr(snn, "spiking_net", snn)
    if isinstance(net, sinabs.Network):
        net = net.spiking_model
    steps = infer_num_timesteps(snn, num_timesteps)
    if states.dim() < 3:
        raise ValueError(f"states must be [..., C, H, W], got shape {tuple(states.shape)}")
    lead = states.shape[:-3]
    flat = states.reshape(-1, *states.shape[-3:]).to(
        device=_module_device(net), dtype=torch.get_default_dtype()
    )
    outputs = []
    with torch.no_grad():
        for chunk in flat.split(batch_size):
            frames = (
                chunk.unsqueeze(1).expand(-1, steps, *chunk.shape[1:]).reshape(-1, *chunk.shape[1:])
            )
            out = run_frames(net, frames)
            outputs.append(out.reshape(chunk.shape[0], steps, -1).sum(1))
    return torch.cat(outputs).reshape(*lead, -1)


def conversion_rate(reference: torch.Tensor, candidate: torch.Tensor) -> float:
    """The paper's CR: fraction of decisions where two networks choose the same action.

    The same rule as :func:`sdqn_torchrl.modules.snn.conversion_rate` (one helper,
    :func:`~sdqn_torchrl.modules.snn.decision_agreement`): a tie at the top of the candidate's
    Q-values (all-zero spike counts included) is a miss.

    Args:
        reference: ANN Q-values ``[..., A]`` or actions ``[...]`` (integer dtype).
        candidate: SNN Q-values or actions, same leading shape.

    Returns:
        Agreement in [0, 1].

    Examples:
        >>> import torch
        >>> conversion_rate(torch.tensor([[0.1, 0.9], [0.8, 0.2]]), torch.tensor([1, 1]))
        0.5
        >>> conversion_rate(torch.tensor([[0.8, 0.2]]), torch.tensor([[0.0, 0.0]]))  # silent
        0.0
    """
    from sdqn_torchrl.modules.snn import decision_agreement

    if reference.numel() == 0 or candidate.numel() == 0:
        raise ValueError("conversion_rate needs at least one decision.")
    agree, _, _ = decision_agreement(reference, candidate)
    return float(agree.float().mean())


def tied_fraction(q_values: torch.Tensor) -> float:
    """Fraction of decisions whose best Q-value is shared by two or more actions.

    Spike-count Q-values tie often (all zero when nothing reaches the output); ``argmax`` then picks
    the lowest action index, so a CR measured on spike counts means little unless this is small.
    Report it next to the CR.

    Examples:
        >>> import torch
        >>> tied_fraction(torch.tensor([[0.0, 0.0, 0.0], [1.0, 3.0, 2.0]]))
        0.5
    """
    if q_values.numel() == 0:
        raise ValueError("tied_fraction needs at least one decision.")
    best = q_values.max(-1, keepdim=True).values
    return float(((q_values == best).sum(-1) > 1).float().mean())
