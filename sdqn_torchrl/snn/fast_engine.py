"""The fast inference engine of :class:`~sdqn_torchrl.snn.SpikingQNet`.

It runs the same modules as sinabs but computes the first layer once (its input is constant over
time), keeps the IF state in local tensors updated in place, skips the state update after the
last step and follows sinabs' arithmetic step by step (``trunc(v / V_th)`` spikes, ``v - s * V_th``
reset, ``relu(v - v_min) + v_min`` floor), so that both engines agree exactly.
"""

from __future__ import annotations

from collections.abc import Iterator

import sinabs.layers as sl
import torch
from sinabs.activation import MembraneSubtract, MultiSpike, SingleSpike
from torch import nn

from sdqn_torchrl.snn.sequence import pair

__all__ = ["check_fast_layer", "forward_fast", "time_sum"]


def time_sum(steps: Iterator[torch.Tensor]) -> torch.Tensor:
    """The sum of per-step outputs in the order t = 0, 1, ... (a fresh tensor).

    Examples:
        >>> import torch
        >>> time_sum(iter([torch.ones(2), torch.ones(2)])).tolist()
        [2.0, 2.0]
    """
    # One fixed summation order (t = 0, 1, ...) shared by both engines, so that they agree exactly.
    steps = iter(steps)
    total = next(steps).clone()
    for step in steps:
        total += step
    return total


def check_fast_layer(index: int, layer: sl.IAFSqueeze) -> None:
    """Raise unless ``layer`` is an IF neuron the fast engine simulates exactly."""
    reset = layer.reset_fn
    ok = (
        layer.spike_fn in (MultiSpike, SingleSpike)
        and isinstance(reset, MembraneSubtract)
        and reset.subtract_value is None
        and getattr(layer, "tau_syn", None) is None
        and layer.spike_threshold.numel() == 1
        and (layer.min_v_mem is None or layer.min_v_mem.numel() == 1)
    )
    if not ok:
        raise ValueError(
            f"spiking_net layer {index} ({layer!r}) is not an IF neuron the fast engine simulates "
            "(MultiSpike/SingleSpike, MembraneSubtract, scalar threshold, no synaptic current); "
            "use engine='sinabs'."
        )


def _empty_rows(like: torch.Tensor, rows: int) -> torch.Tensor:
    channels_last = (
        like.dim() == 4
        and not like.is_contiguous()
        and like.is_contiguous(memory_format=torch.channels_last)
    )
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    return torch.empty(
        (rows, *like.shape[1:]), dtype=like.dtype, device=like.device, memory_format=fmt
    )


def _if_fast(
    layer: sl.IAFSqueeze, z: torch.Tensor, timed: bool, b: int, steps: int
) -> torch.Tensor:
    """sinabs' IF update (``lif_forward_single`` with alpha = 1), state kept locally, in place.

    ``z`` holds the input currents, ``[steps * b, ...]`` time-major, or ``[b, ...]`` when they are
    the same at every step. Returns the spikes, ``[steps * b, ...]`` time-major.
    """
    threshold, v_min = layer.spike_threshold, layer.min_v_mem
    unit = threshold.item() == 1.0  # v / 1 and s * 1 are exact: skip those ops
    multi = layer.spike_fn is MultiSpike
    out = torch.empty_like(z) if timed else _empty_rows(z, steps * b)
    v = None  # at rest: v(0) = 0, so v(0) + z(1) is z(1) itself
    for t in range(steps):
        current = z[t * b : (t + 1) * b] if timed else z
        s = out[t * b : (t + 1) * b]
        u = current if v is None else v.add_(current)  # v(t-1) + z(t)
        if multi:
            # sinabs MultiSpike: (u > 0) * trunc(u / V_th) = trunc(u / V_th) clamped at 0. With
            # V_th = 1 use floor (= trunc for u > 0): torch.trunc is not vectorised on CPU (25x
            # slower here), floor and the trunc-mode division are.
            if unit:
                torch.floor(u, out=s)
            else:
                torch.div(u, threshold, rounding_mode="trunc", out=s)
            s.clamp_(min=0)
        elif unit:  # SingleSpike: u - 1 >= 0, i.e. floor(u) clamped to [0, 1] (faster than ge)
            torch.floor(u, out=s).clamp_(0, 1)
        else:  # SingleSpike: u - V_th >= 0, i.e. u >= V_th
            torch.ge(u, threshold, out=s)
        if t == steps - 1:
            break  # the state after the last step is never read (next decision starts at rest)
        reset = s if unit else s * threshold  # subtractive reset
        v = torch.sub(u, reset) if v is None else u.sub_(reset)
        if v_min is not None:
            v.sub_(v_min).relu_().add_(v_min)  # sinabs' floor: relu(v - v_min) + v_min
    return out


def forward_fast(spiking_net: nn.Sequential, x: torch.Tensor, steps: int) -> torch.Tensor:
    """One decision per row of ``x`` (``[b, *event]``): per-action values ``[b, A]`` (summed over
    the ``steps`` time steps, divided by ``steps``) in sinabs' arithmetic. In-place updates: call it
    under ``torch.no_grad()``."""
    # Rows are time-major inside (row t * b + j is step t of state j), so a time step is a
    # contiguous block; convolutions and pooling act per row, the IF loop per block.
    b = x.shape[0]
    h, timed = x, False  # timed=False: h is the same at every step (the input, layer 1)
    for layer in spiking_net:
        if isinstance(layer, sl.IAFSqueeze):
            h = _if_fast(layer, h, timed, b, steps)
            timed = True
        elif isinstance(layer, sl.SumPool2d):
            kh, kw = pair(layer.kernel_size)
            stride = layer.stride if layer.stride is not None else layer.kernel_size
            # avg * k^2 is the exact sum for spike counts (small integers).
            h = nn.functional.avg_pool2d(h, (kh, kw), pair(stride), ceil_mode=layer.ceil_mode).mul_(
                kh * kw
            )
        else:
            h = layer(h)
    if not timed:  # only reachable without spiking layers, which __init__ rejects
        raise RuntimeError("spiking_net has no IAFSqueeze layer")
    h = h.reshape(steps * b, -1)
    return time_sum(h[t * b : (t + 1) * b] for t in range(steps)) / steps
