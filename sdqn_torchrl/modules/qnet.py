"""The paper's convolutional Q-network (Table I) and the baselines built on its trunk."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

__all__ = [
    "PaperQNet",
    "DuelingQNet",
    "PaperActorNet",
    "PaperValueNet",
    "paper_trunk",
    "kaiming_init_",
    "run_low_precision",
]


def _pool_sizes(grid_shape: Sequence[int]) -> tuple[int, int]:
    height, width = int(grid_shape[0]), int(grid_shape[1])
    if height % 4 or width % 4 or height < 4 or width < 4:
        raise ValueError(
            f"PaperQNet needs a grid whose sides are multiples of 4 (two 2x2 poolings, then one "
            f"pooling to 1x1), got {height}x{width}. Pad the layout with wall cells to a multiple of 4."
        )
    return height // 4, width // 4


def paper_trunk(
    in_channels: int, grid_shape: Sequence[int] = (16, 16), bias: bool = True
) -> list[nn.Module]:
    """Layers 1-7 of the paper's Table I (convolutions, ReLUs and average poolings).

    The last pooling reduces the 4x4 map (for a 16x16 grid) to 1x1; for other grids its kernel is
    ``(H/4, W/4)``. Pooling follows the ReLU so that, after conversion, it pools spikes.

    Args:
        in_channels: number of binary observation planes.
        grid_shape: ``(H, W)`` of the warehouse grid; both multiples of 4.
        bias: whether the convolutions have biases (the SNN conversion removes them).

    Returns:
        The list of modules, ready for ``nn.Sequential``.
    """
    last_pool = _pool_sizes(grid_shape)

    def conv(cin: int, cout: int) -> nn.Conv2d:
        return nn.Conv2d(cin, cout, kernel_size=3, padding=1, bias=bias)

    return [
        conv(in_channels, 32),
        nn.ReLU(),
        conv(32, 32),
        nn.ReLU(),
        conv(32, 32),
        nn.ReLU(),
        nn.AvgPool2d(2),
        conv(32, 64),
        nn.ReLU(),
        conv(64, 32),
        nn.ReLU(),
        nn.AvgPool2d(2),
        conv(32, 128),
        nn.ReLU(),
        conv(128, 32),
        nn.ReLU(),
        nn.AvgPool2d(last_pool),
    ]


def kaiming_init_(module: nn.Module) -> nn.Module:
    """Kaiming-normal weights and zero biases for every convolution of ``module`` (in place).

    With PyTorch's default init, the sparse one-hot planes followed by three average poolings shrink
    the input-dependent part of the output to ~1e-5 of the first layer's, so an untrained Q-network
    ignores its input and DQN locks onto one action. Kaiming-normal keeps the signal alive.
    """
    for layer in module.modules():
        if isinstance(layer, (nn.Conv2d, nn.Linear)):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
    return module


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


class _GridNet(nn.Module):
    """Shared plumbing: accepts ``[*B, C, H, W]`` with any number of leading dims."""

    net: nn.Sequential

    def __init__(self, in_channels: int, grid_shape: Sequence[int]) -> None:
        super().__init__()
        self.in_channels = int(in_channels)
        self.grid_shape = (int(grid_shape[0]), int(grid_shape[1]))

    #: compute dtype of the convolutions (``set_precision``); ``None``: fp32, no autocast
    _autocast_dtype: torch.dtype | None = None
    _channels_last: bool = False

    def _flatten_input(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Size]:
        if x.dim() < 3 or x.shape[-3] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__} expects input [..., {self.in_channels}, H, W], got shape "
                f"{tuple(x.shape)}; check the encoder's channel list matches `in_channels`."
            )
        lead = x.shape[:-3]
        flat = x.reshape(-1, *x.shape[-3:])
        # one copy per batch: bool planes go straight to the compute dtype and memory format
        dtype = flat.dtype
        if not torch.is_floating_point(flat):
            dtype = self._autocast_dtype or torch.get_default_dtype()
        fmt = torch.channels_last if self._channels_last else torch.preserve_format
        return flat.to(dtype=dtype, memory_format=fmt), lead

    def _run(self, layers: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
        """``layers(x)`` in the compute dtype (see :func:`run_low_precision`)."""
        if self._autocast_dtype is None:
            return layers(x)
        return run_low_precision(layers, x.to(self._autocast_dtype), self._autocast_dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat, lead = self._flatten_input(x)
        return self._run(self.net, flat).float().reshape(*lead, -1)

    def channels_last_(self, enabled: bool = True, weights: bool = True) -> _GridNet:
        """Feed inputs (and, with ``weights``, store weights) in ``channels_last``: ~1.3x faster
        fp32 convs on CPU, ~1.8x in bf16 (oneDNN's native layout;
        ``benchmarks/bench_training.py``).

        In bf16 the weights are cast into the input's layout at every call anyway, so
        ``weights=False`` costs nothing there and keeps the fp32 master weights contiguous (what
        torch.distributed's gloo backend can send). ``enabled=False`` returns to the contiguous
        layout.
        """
        if not enabled:
            self.to(memory_format=torch.contiguous_format)
        elif weights:
            self.to(memory_format=torch.channels_last)
        self._channels_last = bool(enabled)
        return self

    def set_precision(self, precision: str) -> _GridNet:
        """Compute dtype of the forward pass: ``"fp32"`` or ``"bf16"``.

        In bf16 the convolutions run on bf16 copies of the weights cast at each call
        (:func:`run_low_precision`, a leaner equivalent of ``torch.autocast`` that also fuses
        each convolution with its ReLU on CPU). Weights stay fp32 and the output is always fp32, so
        losses, TD targets and priorities built on it are fp32. ``"auto"`` is resolved by
        :func:`sdqn_torchrl.training.precision.resolve_precision`. A new network is fp32; a
        state dict carries no precision.

        Examples:
            >>> import torch
            >>> net = PaperQNet(5, 5).set_precision("bf16")
            >>> net(torch.zeros(2, 5, 16, 16, dtype=torch.bool)).dtype
            torch.float32
        """
        if precision not in ("fp32", "bf16"):
            raise ValueError(
                f"precision must be 'fp32' or 'bf16' (resolve 'auto' with "
                f"sdqn_torchrl.training.precision.resolve_precision), got {precision!r}"
            )
        self._autocast_dtype = torch.bfloat16 if precision == "bf16" else None
        return self

    @property
    def precision(self) -> str:
        """``"fp32"`` or ``"bf16"`` (see :meth:`set_precision`)."""
        return "fp32" if self._autocast_dtype is None else "bf16"


class PaperQNet(_GridNet):
    """The paper's nine-layer convolutional DQN (Table I).

    ``net`` is a plain ``nn.Sequential`` (conv, ReLU, ..., 1x1 conv, flatten) so that ANN-to-SNN
    conversion (``sinabs.from_model``) and the Speck mapper can walk it layer by layer.

    Args:
        in_channels: observation planes (5 in the paper).
        num_actions: 5 (up, right, down, left, stay) or 4 in the paper's single-AGV setting.
        grid_shape: ``(H, W)`` of the layout, multiples of 4 (16x16 in the paper).
        bias: convolution biases (the SNN is built without them).
        init: ``"kaiming"`` (default, see :func:`kaiming_init_`) or ``"default"`` (PyTorch's).

    Examples:
        >>> import torch
        >>> net = PaperQNet(in_channels=5, num_actions=5)
        >>> net(torch.zeros(3, 2, 5, 16, 16)).shape  # any leading dims, e.g. [envs, agents]
        torch.Size([3, 2, 5])
    """

    def __init__(
        self,
        in_channels: int = 5,
        num_actions: int = 5,
        grid_shape: Sequence[int] = (16, 16),
        bias: bool = True,
        init: str = "kaiming",
    ) -> None:
        super().__init__(in_channels, grid_shape)
        if num_actions < 1:
            raise ValueError(f"num_actions must be >= 1, got {num_actions}")
        self.num_actions = int(num_actions)
        self.bias = bool(bias)
        self.net = nn.Sequential(
            *paper_trunk(in_channels, self.grid_shape, bias=bias),
            nn.Conv2d(32, 512, kernel_size=1, bias=bias),
            nn.ReLU(),
            nn.Conv2d(512, num_actions, kernel_size=1, bias=bias),
            nn.Flatten(),
        )
        if init == "kaiming":
            kaiming_init_(self)
        elif init != "default":
            raise ValueError(f"init must be 'kaiming' or 'default', got {init!r}")

    def architecture(self) -> dict:
        """What a checkpoint must match to be loaded into this network."""
        return {
            "class": type(self).__name__,
            "in_channels": self.in_channels,
            "num_actions": self.num_actions,
            "grid_shape": list(self.grid_shape),
            "bias": self.bias,
        }


class DuelingQNet(_GridNet):
    """Dueling DQN baseline (Wang et al. 2016) on the paper's trunk.

    ``Q(s, a) = V(s) + A(s, a) - mean_a A(s, a)``, both heads 1x1 convolutions (512 hidden) like the
    paper's layers 8-9.

    Examples:
        >>> import torch
        >>> DuelingQNet(5, 5)(torch.zeros(4, 5, 16, 16)).shape
        torch.Size([4, 5])
    """

    def __init__(
        self,
        in_channels: int = 5,
        num_actions: int = 5,
        grid_shape: Sequence[int] = (16, 16),
        bias: bool = True,
    ) -> None:
        super().__init__(in_channels, grid_shape)
        self.num_actions = int(num_actions)
        self.bias = bool(bias)
        self.net = nn.Sequential(*paper_trunk(in_channels, self.grid_shape, bias=bias))
        self.value = nn.Sequential(
            nn.Conv2d(32, 512, 1, bias=bias), nn.ReLU(), nn.Conv2d(512, 1, 1, bias=bias)
        )
        self.advantage = nn.Sequential(
            nn.Conv2d(32, 512, 1, bias=bias), nn.ReLU(), nn.Conv2d(512, num_actions, 1, bias=bias)
        )
        kaiming_init_(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat, lead = self._flatten_input(x)
        features = self._run(self.net, flat)
        value = self._run(self.value, features).flatten(1).float()
        advantage = self._run(self.advantage, features).flatten(1).float()
        q = value + advantage - advantage.mean(dim=-1, keepdim=True)
        return q.reshape(*lead, -1)

    def architecture(self) -> dict:
        return {
            "class": type(self).__name__,
            "in_channels": self.in_channels,
            "num_actions": self.num_actions,
            "grid_shape": list(self.grid_shape),
            "bias": self.bias,
        }


class PaperActorNet(PaperQNet):
    """Policy network (action logits) for the PPO / actor-critic baselines: the paper's topology."""


class PaperValueNet(PaperQNet):
    """State-value network (one output) for the PPO / actor-critic baselines."""

    def __init__(
        self, in_channels: int = 5, grid_shape: Sequence[int] = (16, 16), bias: bool = True
    ) -> None:
        super().__init__(in_channels, 1, grid_shape, bias=bias)
