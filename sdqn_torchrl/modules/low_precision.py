"""The grid nets' lean low-precision forward: explicit weight casts and a fused conv + ReLU.

:func:`run_low_precision` replaces ``torch.autocast`` for the paper's network family
(convolutions, ReLU, average pooling, flatten): each weight is cast once per call, and on CPU a
convolution followed by a ReLU runs as one oneDNN call (:class:`_ConvReLU`) when this torch build
has the op. :class:`~sdqn_torchrl.modules.PaperQNet` and its relatives call it when their
precision is ``"bf16"``.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

__all__ = [
    "BF16_OVERRIDE_ENV",
    "SMALL_MAP_PIXELS",
    "bf16_conv_supported",
    "bf16_unsupported_reason",
    "run_low_precision",
]

#: Environment variable that overrides the bf16 probe: ``"1"`` (supported) or ``"0"`` (not).
#: Tests set it to simulate a CPU of the other kind; child processes inherit it.
BF16_OVERRIDE_ENV = "SDQN_BF16_CONV"

# oneDNN's bf16 convolution needs one of these feature sets (its own error message names them)
_ONEDNN_BF16_FEATURE_SETS = (("avx_ne_convert",), ("avx512bw", "avx512vl", "avx512dq"))


def _fused_conv_relu_op():
    """oneDNN's convolution with a fused ReLU post-op (``None`` where this torch build has none).

    ``torch.ops.mkldnn._convolution_pointwise`` is what inductor emits for conv + ReLU on CPU;
    it is a private op, so its presence is probed once and every caller falls back to
    ``conv2d`` + ``relu`` without it.
    """
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        return torch.ops.mkldnn._convolution_pointwise
    except (AttributeError, RuntimeError):  # pragma: no cover - builds without the op
        return None


_FUSED = _fused_conv_relu_op()


def _cpu_flags(path: str | Path = "/proc/cpuinfo") -> frozenset[str] | None:
    """The ``flags`` of the first CPU in ``/proc/cpuinfo``; ``None`` where the file is absent."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return None


@functools.cache
def _probe_bf16_conv() -> str | None:
    """Run one tiny bf16 conv + ReLU forward and backward the way the grid nets do.

    Returns ``None`` when it works, else oneDNN's error message. A probe call, not a flag
    check: which kernels exist depends on the torch build as well as on the CPU.
    """
    with torch.random.fork_rng(devices=[]):  # the probe leaves the global RNG as it was
        layers = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1), nn.ReLU(), nn.Conv2d(4, 2, 1))
    x = torch.ones(2, 2, 4, 4, dtype=torch.bfloat16).contiguous(memory_format=torch.channels_last)
    try:
        out = run_low_precision(layers, x, torch.bfloat16)
        out.float().sum().backward()
        with torch.inference_mode():
            run_low_precision(layers, x, torch.bfloat16)
    except RuntimeError as err:
        return str(err).strip().splitlines()[0]
    return None


def bf16_conv_supported() -> bool:
    """Whether this CPU (and torch build) can run the grid nets' bf16 convolutions.

    oneDNN's bf16 convolution needs ``avx_ne_convert`` or ``avx512bw`` + ``avx512vl`` +
    ``avx512dq``; on an AVX2-only CPU every bf16 convolution raises deep inside oneDNN. The
    answer comes from one tiny forward + backward pass (cached for the process); the
    environment variable :data:`BF16_OVERRIDE_ENV` (``"0"`` / ``"1"``) overrides it.

    Examples:
        >>> isinstance(bf16_conv_supported(), bool)
        True
    """
    override = os.environ.get(BF16_OVERRIDE_ENV)
    if override is not None:
        if override not in ("0", "1"):
            raise ValueError(f"{BF16_OVERRIDE_ENV} must be '0' or '1', got {override!r}")
        return override == "1"
    return _probe_bf16_conv() is None


def bf16_unsupported_reason() -> str:
    """Why bf16 cannot run here, in one line naming the missing CPU features and the fix.

    Examples:
        >>> isinstance(bf16_unsupported_reason(), str)
        True
    """
    flags = _cpu_flags()
    if flags is None:
        missing = "oneDNN's bf16 convolution (avx_ne_convert, or avx512bw + avx512vl + avx512dq)"
    else:
        options = [
            " + ".join(f for f in features if f not in flags)
            for features in _ONEDNN_BF16_FEATURE_SETS
        ]
        missing = " or ".join(o for o in options if o) or "a bf16 convolution kernel"
    return (
        f"precision=bf16 needs a CPU with bf16 convolutions, and this one lacks {missing}; "
        "use precision=fp32 or precision=auto (auto picks fp32 here)"
    )


def _conv_relu_nograd(x: torch.Tensor, conv: nn.Conv2d, weight, bias) -> torch.Tensor:
    return _FUSED(
        x, weight, bias, list(conv.padding), list(conv.stride), list(conv.dilation),
        conv.groups, "relu", [], "",
    )  # fmt: skip


class _ConvReLU(torch.autograd.Function):
    """``relu(conv2d(x, w, b))`` in one oneDNN call; backward through the saved output.

    The ReLU's backward needs only its output (``grad * (y > 0)``), so nothing but ``x``, ``w``
    and ``y`` is saved, and the forward skips the separate elementwise pass.
    """

    @staticmethod
    def forward(ctx, x, weight, bias, conv):  # type: ignore[override]
        y = _conv_relu_nograd(x, conv, weight, bias)
        ctx.save_for_backward(x, weight, y)
        ctx.conv = (list(conv.stride), list(conv.padding), list(conv.dilation), conv.groups)
        ctx.has_bias = bias is not None
        return y

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        x, weight, y = ctx.saved_tensors
        stride, padding, dilation, groups = ctx.conv
        grad = torch.ops.aten.threshold_backward(grad, y, 0)
        if ctx.needs_input_grad[1] and _small_map_weight_grad(x, stride, dilation, groups):
            return _small_map_backward(ctx, grad, x, weight, padding)
        mask = [ctx.needs_input_grad[0], ctx.needs_input_grad[1], ctx.has_bias]
        gx, gw, gb = torch.ops.aten.convolution_backward(
            grad,
            x,
            weight,
            [weight.shape[0]] if ctx.has_bias else None,
            stride,
            padding,
            dilation,
            False,
            [0, 0],
            groups,
            mask,
        )
        return gx, gw, gb if ctx.has_bias else None, None


#: feature maps up to this many pixels get their weight gradient from a forward convolution
#: (see :func:`_small_map_backward`)
SMALL_MAP_PIXELS = 16


def _small_map_weight_grad(x: torch.Tensor, stride, dilation, groups) -> bool:
    return (
        x.shape[-1] * x.shape[-2] <= SMALL_MAP_PIXELS
        and groups == 1
        and all(s == 1 for s in stride)
        and all(d == 1 for d in dilation)
    )


def _small_map_backward(ctx, grad, x, weight, padding):
    """Gradients of a stride-1 convolution on a small map, weight gradient as a convolution.

    ``dW[o, i, u, v] = sum_{n, h, w} x_pad[n, i, h + u, w + v] * g[n, o, h, w]`` is itself a
    convolution: of ``x`` with channels and batch swapped (``[C_in, N, H, W]``) by ``g`` read as
    ``C_out`` filters of size ``H x W`` over ``N`` channels. On 4x4 maps oneDNN's forward kernel
    does this in about half the time of its backward-weights kernel (whose reduction over
    ``N*H*W`` pixels is split badly for so few pixels; ``benchmarks/bench_training.py``); the
    input gradient stays oneDNN's. Same sums, accumulated in fp32 and rounded once, like the
    backward-weights kernel.
    """
    fmt = torch.channels_last
    xt = x.transpose(0, 1).contiguous(memory_format=fmt)
    gt = grad.transpose(0, 1).contiguous(memory_format=fmt)
    gw = F.conv2d(xt, gt, None, 1, padding).transpose(0, 1)
    gb = grad.sum((0, 2, 3), dtype=torch.float32).to(grad.dtype) if ctx.has_bias else None
    gx = None
    if ctx.needs_input_grad[0]:
        stride, _, dilation, groups = ctx.conv
        gx = torch.ops.aten.convolution_backward(
            grad, x, weight, None, stride, padding, dilation, False, [0, 0], groups,
            [True, False, False],
        )[0]  # fmt: skip
    return gx, gw, gb, None


def _is_pointwise(layer: nn.Module) -> bool:
    # on a 1x1 map, such a convolution is a linear layer
    return (
        type(layer) is nn.Conv2d
        and layer.kernel_size == (1, 1)
        and layer.stride == (1, 1)
        and layer.padding == (0, 0)
        and layer.groups == 1
    )


def _is_channels_last(x: torch.Tensor) -> bool:
    # a [N, C, 1, 1] tensor is both: prefer the layout its strides were made for
    return x.is_contiguous(memory_format=torch.channels_last) and not (
        x.is_contiguous() and x.shape[-1] * x.shape[-2] > 1
    )


def run_low_precision(layers: nn.Sequential, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``layers(x)`` with every convolution computed in ``dtype`` from explicitly cast weights.

    The lean replacement of ``torch.autocast`` for this network family (convolutions, ReLU,
    average pooling, flatten): each weight is cast once per call, the input must already be in
    ``dtype``, and on CPU each convolution + ReLU pair is one oneDNN call with a fused ReLU
    (with a hand-written backward when gradients are needed). Same outputs and gradients as
    autocast, less time (``benchmarks/bench_update_variants.py``).
    Weights and their gradients stay in their own (fp32) dtype: the cast is differentiable.
    """
    modules = list(layers)
    fused = _FUSED is not None and x.device.type == "cpu"
    # the cast also lays the weights out like the input: fp32 master weights may stay in the
    # default layout (torch.distributed's gloo sends only contiguous tensors)
    fmt = torch.channels_last if x.dim() == 4 and _is_channels_last(x) else torch.preserve_format
    i = 0
    squeezed = False  # x is [N, C] for [N, C, 1, 1]
    while i < len(modules):
        layer = modules[i]
        one_pixel = squeezed or (x.dim() == 4 and x.shape[-2:] == (1, 1))
        if fused and one_pixel and _is_pointwise(layer):
            # the head (1x1 convolutions after the last pooling): one GEMM each, not a
            # convolution primitive; the map is [N, C] until a layer that needs [N, C, 1, 1]
            weight = layer.weight.to(dtype).reshape(layer.out_channels, layer.in_channels)
            bias = layer.bias.to(dtype) if layer.bias is not None else None
            x = F.linear(x.reshape(x.shape[0], -1), weight, bias)
            squeezed = True
            if i + 1 < len(modules) and type(modules[i + 1]) is nn.ReLU:
                x = torch.relu(x)
                i += 1
            i += 1
            continue
        if squeezed:
            x, squeezed = x[:, :, None, None], False
        if type(layer) is nn.Conv2d and layer.padding_mode == "zeros":
            weight = layer.weight.to(dtype=dtype, memory_format=fmt)
            bias = layer.bias.to(dtype) if layer.bias is not None else None
            relu = i + 1 < len(modules) and type(modules[i + 1]) is nn.ReLU
            if relu and fused:
                if torch.is_grad_enabled() and (weight.requires_grad or x.requires_grad):
                    x = _ConvReLU.apply(x, weight, bias, layer)
                else:
                    x = _conv_relu_nograd(x, layer, weight, bias)
                i += 2
                continue
            x = F.conv2d(x, weight, bias, layer.stride, layer.padding, layer.dilation, layer.groups)
        else:
            x = layer(x)
        i += 1
    return x[:, :, None, None] if squeezed else x
