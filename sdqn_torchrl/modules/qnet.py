"""The paper's convolutional Q-network (Table I) and the baselines built on its trunk."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from sdqn_torchrl.modules.low_precision import (
    bf16_conv_supported,
    bf16_unsupported_reason,
    run_low_precision,
)

__all__ = [
    "PaperQNet",
    "DuelingQNet",
    "PaperActorNet",
    "PaperValueNet",
    "paper_trunk",
    "kaiming_init_",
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
        state dict carries no precision. ``"bf16"`` on a CPU without bf16 convolutions
        (:func:`~sdqn_torchrl.modules.low_precision.bf16_conv_supported`) is refused here, with
        the missing CPU features in the message, instead of failing inside oneDNN later.

        Examples:
            >>> import torch
            >>> from sdqn_torchrl.training.precision import resolve_precision
            >>> net = PaperQNet(5, 5).set_precision(resolve_precision("auto"))  # bf16 if fast
            >>> net(torch.zeros(2, 5, 16, 16, dtype=torch.bool)).dtype
            torch.float32
        """
        if precision not in ("fp32", "bf16"):
            raise ValueError(
                f"precision must be 'fp32' or 'bf16' (resolve 'auto' with "
                f"sdqn_torchrl.training.precision.resolve_precision), got {precision!r}"
            )
        param = next(self.parameters(), None)
        on_cpu = param is None or param.device.type == "cpu"
        if precision == "bf16" and on_cpu and not bf16_conv_supported():
            raise ValueError(bf16_unsupported_reason())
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
