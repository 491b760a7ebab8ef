"""Spiking Q-network: a trained ANN converted to integrate-and-fire neurons with sinabs.

The paper's conversion (section "Robust ANN-to-SNN Conversion and Error Alleviation"): every ReLU
becomes an IF neuron with subtractive reset and threshold 1 (``sinabs.from_model``, ``IAFSqueeze``),
the biases are removed, the first layer's weights are multiplied by ``k`` so that the first spikes
come early, and a decision integrates ``T`` time steps over which the binary observation is
presented unchanged. The per-action value is the output spike count over ``T`` (or the output
layer's membrane potential over ``T``); the greedy action is its argmax.

:class:`SpikingQNet` keeps the ANN's interface (``[..., C, H, W] -> [..., num_actions]``), so it
replaces the ANN inside a ``QValueActor`` (:func:`to_spiking_policy`) and every evaluation tool runs
it unchanged. :func:`conversion_rate` is the paper's CR.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Iterator, Sequence

import sinabs
import sinabs.layers as sl
import torch
from sinabs.activation import MembraneSubtract, MultiSpike, SingleSpike
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import QValueModule

__all__ = [
    "READOUTS",
    "SPIKE_MODES",
    "SpikingQNet",
    "conversion_rate",
    "conversion_stats",
    "decision_agreement",
    "to_spiking_policy",
]

#: ``spike_mode`` -> sinabs spike function. ``"multi"`` (sinabs' default) emits ``floor(v / V_th)``
#: spikes per step; ``"single"`` at most one, as the chip does per input event.
SPIKE_MODES = {"multi": MultiSpike, "single": SingleSpike}
#: ``"spikes"``: output spike count / T (a spiking output layer, as on the chip); ``"membrane"``:
#: the output layer integrates without firing, value = membrane potential after T steps / T.
READOUTS = ("spikes", "membrane")

_WEIGHT_LAYERS = (nn.Conv2d, nn.Linear)
_ANN_LAYERS = (nn.Conv2d, nn.ReLU, nn.AvgPool2d, nn.Flatten, nn.Linear)
_SNN_LAYERS = (nn.Conv2d, nn.Linear, sl.IAFSqueeze, sl.SumPool2d, nn.AvgPool2d, nn.Flatten)
_ENGINES = ("fast", "sinabs")


def _flatten_sequential(module: nn.Module) -> list[nn.Module]:
    if isinstance(module, nn.Sequential):
        return [leaf for child in module.children() for leaf in _flatten_sequential(child)]
    return [module]


def _ann_layers(ann: nn.Module) -> list[nn.Module]:
    """The layer list of a plain feed-forward ANN: an ``nn.Sequential`` or a ``PaperQNet``-like
    module whose only child is the ``nn.Sequential`` ``.net``."""
    if isinstance(ann, nn.Sequential):
        return _flatten_sequential(ann)
    children = dict(ann.named_children())
    if isinstance(getattr(ann, "net", None), nn.Sequential) and list(children) == ["net"]:
        return _flatten_sequential(ann.net)
    raise TypeError(
        f"SpikingQNet.from_ann converts a plain layer stack: an nn.Sequential or a module whose only "
        f"child is an nn.Sequential `.net` (like PaperQNet). {type(ann).__name__} has children "
        f"{list(children)}; branched heads (e.g. DuelingQNet's value/advantage mean subtraction) "
        "have no IF equivalent. Distil it into a PaperQNet(bias=False) first "
        "(sdqn_torchrl.training.distill)."
    )


def _event_ndim(layers: Sequence[nn.Module]) -> int:
    first = next((m for m in layers if isinstance(m, _WEIGHT_LAYERS)), None)
    if first is None:
        raise ValueError("The network has no Conv2d or Linear layer to convert.")
    return 3 if isinstance(first, nn.Conv2d) else 1


def _pair(value) -> tuple[int, int]:
    if isinstance(value, (tuple, list)):
        return (int(value[0]), int(value[-1]))
    return (int(value), int(value))


def _check_timesteps(timesteps) -> int:
    if isinstance(timesteps, bool) or not isinstance(timesteps, (int, float)):
        raise TypeError(f"timesteps must be an integer >= 1, got {timesteps!r}")
    if timesteps != int(timesteps) or timesteps < 1:
        raise ValueError(
            f"timesteps must be an integer >= 1 (time steps integrated per decision; the paper "
            f"uses 4), got {timesteps!r}"
        )
    return int(timesteps)


def _check_positive(name: str, value, hint: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a positive number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}; {hint}")
    return value


def _check_choice(name: str, value, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"Unknown {name} {value!r}; choose one of {list(choices)}.")
    return value


def _time_sum(steps: Iterator[torch.Tensor]) -> torch.Tensor:
    # One fixed summation order (t = 0, 1, ...) shared by both engines, so that they agree exactly.
    steps = iter(steps)
    total = next(steps).clone()
    for step in steps:
        total += step
    return total


class SpikingQNet(nn.Module):
    """Integrate-and-fire version of a Q-network, with the ANN's input and output shapes.

    Build it with :meth:`from_ann`. ``spiking_net`` is the sinabs network (an ``nn.Sequential`` of
    ``Conv2d`` / ``IAFSqueeze`` / ``SumPool2d`` / ``Flatten``, input ``(B*T, C, H, W)``) that the
    export code counts synaptic operations on, writes to NIR and maps onto Speck.

    A forward call is one decision for every state of the batch: the states are presented at each
    of the ``T`` time steps, the neurons start from rest (``v = 0``) and the per-action values
    ``[..., num_actions]`` are the output spike counts / T (``readout="spikes"``) or the output
    membrane potential / T (``readout="membrane"``). Spike counts tie often at small T; the greedy
    action is then the lowest index (``argmax``, as in ``QValueModule``).

    Two engines compute the same function. ``"sinabs"`` runs ``spiking_net`` with
    ``sinabs.reset_states`` semantics (and surrogate gradients, if you train through it).
    ``"fast"`` (default, inference only) reuses the same modules but computes the first layer once
    (its input is constant over time), keeps the IF state in local tensors updated in place, skips
    the state update after the last step and processes the batch in ``chunk_size`` blocks that stay
    in cache. Both follow sinabs' arithmetic step by step (``trunc(v / V_th)`` spikes,
    ``v - s * V_th`` reset, ``relu(v - v_min) + v_min`` floor); they can differ only where a
    convolution's rounding depends on its batch size (the backend may pick another algorithm).

    Args:
        spiking_net: a sinabs ``nn.Sequential`` built with ``num_timesteps`` (see :meth:`from_ann`).
        timesteps: T, time steps per decision.
        readout: ``"spikes"`` (the network must end in a spiking layer, optionally followed by
            ``Flatten``) or ``"membrane"`` (it must end in a weight layer).
        engine: ``"fast"`` or ``"sinabs"``.
        chunk_size: decisions per block in the fast engine (``None``: the whole batch at once).
        first_layer_scale: the ``k`` that was applied (recorded for reports only).
        grid_shape: ``(H, W)`` of the observation, if known (export code reads it).

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(in_channels=5, num_actions=5, bias=False)
        >>> snn = SpikingQNet.from_ann(ann, timesteps=4, first_layer_scale=7.0)
        >>> obs = torch.rand(3, 2, 5, 16, 16) < 0.05  # [envs, agents, C, H, W], binary planes
        >>> snn(obs).shape
        torch.Size([3, 2, 5])
        >>> bool((snn(obs) * 4).frac().eq(0).all())  # spike counts / T
        True
    """

    def __init__(
        self,
        spiking_net: nn.Sequential,
        timesteps: int = 4,
        *,
        readout: str = "spikes",
        engine: str = "fast",
        chunk_size: int | None = 64,
        first_layer_scale: float = 1.0,
        grid_shape: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(spiking_net, nn.Sequential):
            raise TypeError(
                f"spiking_net must be the nn.Sequential of sinabs layers (sinabs.from_model(...)"
                f".spiking_model), got {type(spiking_net).__name__}; use SpikingQNet.from_ann(ann)."
            )
        self.spiking_net = nn.Sequential(*_flatten_sequential(spiking_net))
        layers = list(self.spiking_net)
        for i, layer in enumerate(layers):
            if not isinstance(layer, _SNN_LAYERS):
                raise ValueError(
                    f"spiking_net layer {i} is {type(layer).__name__}; SpikingQNet runs Conv2d, "
                    "Linear, IAFSqueeze, SumPool2d, AvgPool2d and Flatten layers only."
                )
        if not any(isinstance(m, sl.IAFSqueeze) for m in layers):
            raise ValueError("spiking_net has no IAFSqueeze layer: it is not a converted network.")
        self.readout = _check_choice("readout", readout, READOUTS)
        last = next(m for m in reversed(layers) if not isinstance(m, nn.Flatten))
        if readout == "spikes" and not isinstance(last, sl.IAFSqueeze):
            raise ValueError(
                f"readout='spikes' needs a spiking output layer, but spiking_net ends in "
                f"{type(last).__name__}; convert with SpikingQNet.from_ann(..., readout='spikes') "
                "or use readout='membrane'."
            )
        if readout == "membrane" and not isinstance(last, _WEIGHT_LAYERS):
            raise ValueError(
                f"readout='membrane' reads the last weight layer's current, but spiking_net ends in "
                f"{type(last).__name__}; use readout='spikes'."
            )
        self._event_ndim = _event_ndim(layers)
        first = next(m for m in layers if isinstance(m, _WEIGHT_LAYERS))
        last_weight = next(m for m in reversed(layers) if isinstance(m, _WEIGHT_LAYERS))
        self.in_channels = int(
            first.in_channels if isinstance(first, nn.Conv2d) else first.in_features
        )
        self.num_actions = int(
            last_weight.out_channels
            if isinstance(last_weight, nn.Conv2d)
            else last_weight.out_features
        )
        self.grid_shape = None if grid_shape is None else (int(grid_shape[0]), int(grid_shape[1]))
        self.first_layer_scale = float(first_layer_scale)
        self.engine = engine
        self.chunk_size = chunk_size
        self.timesteps = timesteps

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_ann(
        cls,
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
        engine: str = "fast",
        chunk_size: int | None = 64,
    ) -> SpikingQNet:
        """Convert a trained ANN (the ANN is left untouched).

        Args:
            ann: ``PaperQNet`` (or any module whose only child is an ``nn.Sequential`` ``.net``) or
                an ``nn.Sequential`` of ``Conv2d``, ``ReLU``, ``AvgPool2d``, ``Flatten``, ``Linear``.
            timesteps: T >= 1, time steps per decision (the paper: 4).
            first_layer_scale: k > 0, multiplies the first weight layer (the paper: 1, 3, 5, 7).
            spike_mode: ``"multi"`` (sinabs' ``MultiSpike``) or ``"single"`` (``SingleSpike``).
            readout: ``"spikes"`` (an IF output layer is added after the last weight layer) or
                ``"membrane"``.
            drop_bias: discard non-zero biases instead of refusing the ANN (see Raises).
            threshold: V_th of every IF neuron (the paper: 1).
            min_v_mem: lower bound of the membrane potential (sinabs' ``from_model`` default -1;
                ``None`` for the unbounded IF of the paper's equation).
            sum_pool: replace ``AvgPool2d(k)`` by ``sl.SumPool2d(k)`` and divide the next weight
                layer by k^2 (the same function; exact in floating point for 2x2 and 4x4). NIR and
                Speck pool by summing, so the exported network equals the simulated one.
            engine, chunk_size: see the class docstring.

        Raises:
            TypeError: unsupported ANN structure (branches, unknown layers).
            ValueError: k <= 0, T < 1, unknown ``spike_mode`` / ``readout``, an average pooling
                without an exact sum-pooling form, or non-zero biases without ``drop_bias=True``.
        """
        timesteps = _check_timesteps(timesteps)
        first_layer_scale = _check_positive(
            "first_layer_scale",
            first_layer_scale,
            "k scales the first layer's weights (the paper uses 1, 3, 5, 7).",
        )
        threshold = _check_positive("threshold", threshold, "the paper's IF threshold is 1.")
        spike_fn = SPIKE_MODES[_check_choice("spike_mode", spike_mode, list(SPIKE_MODES))]
        _check_choice("readout", readout, READOUTS)
        _check_choice("engine", engine, _ENGINES)
        if min_v_mem is not None:
            min_v_mem = float(min_v_mem)

        layers = _ann_layers(ann)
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
        _event_ndim(layers)  # raises if there is no weight layer
        biased = [
            (i, float(m.bias.detach().abs().max()))
            for i, m in enumerate(layers)
            if isinstance(m, _WEIGHT_LAYERS) and m.bias is not None and bool(m.bias.detach().any())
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
                if isinstance(layer, _WEIGHT_LAYERS) and layer.bias is not None:
                    layer.bias = None
            first = next(m for m in layers if isinstance(m, _WEIGHT_LAYERS))
            first.weight.mul_(first_layer_scale)
            if sum_pool:
                layers = _avgpool_to_sumpool(layers)
        if readout == "spikes":
            last = max(i for i, m in enumerate(layers) if not isinstance(m, nn.Flatten))
            if type(layers[last]) is not nn.ReLU:
                # A placeholder that from_model turns into the output IF layer; placed before the
                # trailing Flatten so every weight layer feeds a spiking layer, as Speck's cores do.
                layers.insert(last + 1, nn.ReLU())
        converted = sinabs.from_model(
            nn.Sequential(*layers),
            num_timesteps=timesteps,
            spike_threshold=torch.tensor(threshold),
            spike_fn=spike_fn,
            reset_fn=MembraneSubtract(),
            min_v_mem=min_v_mem,
        )
        grid = getattr(ann, "grid_shape", None)
        snn = cls(
            converted.spiking_model,
            timesteps,
            readout=readout,
            engine=engine,
            chunk_size=chunk_size,
            first_layer_scale=first_layer_scale,
            grid_shape=grid,
        )
        return snn.train(ann.training)

    # ------------------------------------------------------------------ properties
    @property
    def timesteps(self) -> int:
        """T, time steps per decision; assigning it updates every ``IAFSqueeze`` layer."""
        return self._timesteps

    @timesteps.setter
    def timesteps(self, value: int) -> None:
        value = _check_timesteps(value)
        for layer in self.spiking_net:
            if isinstance(layer, sl.IAFSqueeze):
                layer.num_timesteps = value
                layer.batch_size = -1
        self._timesteps = value

    @property
    def engine(self) -> str:
        """``"fast"`` or ``"sinabs"`` (see the class docstring)."""
        return self._engine

    @engine.setter
    def engine(self, value: str) -> None:
        _check_choice("engine", value, _ENGINES)
        if value == "fast":
            for i, layer in enumerate(self.spiking_net):
                if isinstance(layer, sl.IAFSqueeze):
                    _check_fast_layer(i, layer)
        self._engine = value

    @property
    def chunk_size(self) -> int | None:
        return self._chunk_size

    @chunk_size.setter
    def chunk_size(self, value: int | None) -> None:
        if value is not None and (isinstance(value, bool) or int(value) != value or value < 1):
            raise ValueError(f"chunk_size must be None or an integer >= 1, got {value!r}")
        self._chunk_size = None if value is None else int(value)

    @property
    def spike_mode(self) -> str:
        """``"multi"`` or ``"single"`` (read from the spiking layers)."""
        modes = {
            name
            for layer in self.spiking_net
            if isinstance(layer, sl.IAFSqueeze)
            for name, fn in SPIKE_MODES.items()
            if layer.spike_fn is fn
        }
        return modes.pop() if len(modes) == 1 else "mixed"

    @property
    def input_shape(self) -> tuple[int, ...] | None:
        """``(C, H, W)`` of one state when the grid is known (used by the export code)."""
        if self._event_ndim == 3 and self.grid_shape is not None:
            return (self.in_channels, *self.grid_shape)
        return None

    def extra_repr(self) -> str:
        return (
            f"timesteps={self.timesteps}, first_layer_scale={self.first_layer_scale:g}, "
            f"spike_mode={self.spike_mode!r}, readout={self.readout!r}, engine={self.engine!r}"
        )

    # ------------------------------------------------------------------ forward
    def expand_time(self, observation: torch.Tensor) -> torch.Tensor:
        """``[B, *event]`` states -> the ``[B*T, *event]`` frames ``spiking_net`` takes (b-major)."""
        steps = self.timesteps
        event = observation.shape[1:]
        return observation.unsqueeze(1).expand(-1, steps, *event).reshape(-1, *event)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Per-action values ``[..., num_actions]`` for states ``[..., C, H, W]`` (one decision)."""
        nd = self._event_ndim
        if observation.dim() < nd or observation.shape[-nd] != self.in_channels:
            expected = (
                f"[..., {self.in_channels}, H, W]" if nd == 3 else f"[..., {self.in_channels}]"
            )
            raise ValueError(
                f"SpikingQNet expects input {expected}, got shape {tuple(observation.shape)}; it "
                "takes the same observation as the ANN it was converted from."
            )
        weight = next(self.spiking_net.parameters())
        lead = observation.shape[:-nd]
        flat = observation.reshape(-1, *observation.shape[-nd:])
        if flat.dtype != weight.dtype:
            flat = flat.to(weight.dtype)
        if flat.shape[0] == 0:
            return flat.new_zeros((*lead, self.num_actions))
        if self.engine == "sinabs":
            out = self._forward_sinabs(flat)
        else:
            # Inference only: the in-place state updates and out= writes carry no gradient.
            grad = torch.no_grad() if torch.is_grad_enabled() else contextlib.nullcontext()
            with grad:
                size = self.chunk_size or flat.shape[0]
                parts = [self._forward_fast(chunk) for chunk in flat.split(size)]
            out = parts[0] if len(parts) == 1 else torch.cat(parts)
        return out.reshape(*lead, -1)

    def reset_states(self) -> None:
        """Return every neuron to rest and forget the state's batch shape.

        Stronger than ``sinabs.reset_states`` (which zeroes states in place): states sized for
        another batch would otherwise be resampled at random by sinabs, and states created under
        ``torch.inference_mode`` could not be zeroed outside it.
        """
        for layer in self.spiking_net.modules():
            if isinstance(layer, sl.StatefulLayer):
                for name, buffer in list(layer.named_buffers(recurse=False)):
                    layer.register_buffer(name, torch.zeros(0, device=buffer.device))

    def _forward_sinabs(self, flat: torch.Tensor) -> torch.Tensor:
        steps = self.timesteps
        self.reset_states()  # every decision starts from rest
        try:
            out = self.spiking_net(self.expand_time(flat))
        finally:
            self.reset_states()  # keep no batch-shaped state (state_dict, devices, next batch)
        out = out.reshape(flat.shape[0], steps, -1)
        return _time_sum(out[:, t] for t in range(steps)) / steps

    def _forward_fast(self, x: torch.Tensor) -> torch.Tensor:
        # Rows are time-major inside (row t * b + j is step t of state j), so a time step is a
        # contiguous block; convolutions and pooling act per row, the IF loop per block.
        steps, b = self.timesteps, x.shape[0]
        h, timed = x, False  # timed=False: h is the same at every step (the input, layer 1)
        for layer in self.spiking_net:
            if isinstance(layer, sl.IAFSqueeze):
                h = _if_fast(layer, h, timed, b, steps)
                timed = True
            elif isinstance(layer, sl.SumPool2d):
                kh, kw = _pair(layer.kernel_size)
                stride = layer.stride if layer.stride is not None else layer.kernel_size
                # avg * k^2 is the exact sum for spike counts (small integers).
                h = nn.functional.avg_pool2d(
                    h, (kh, kw), _pair(stride), ceil_mode=layer.ceil_mode
                ).mul_(kh * kw)
            else:
                h = layer(h)
        if not timed:  # only reachable without spiking layers, which __init__ rejects
            raise RuntimeError("spiking_net has no IAFSqueeze layer")
        h = h.reshape(steps * b, -1)
        return _time_sum(h[t * b : (t + 1) * b] for t in range(steps)) / steps


def _check_fast_layer(index: int, layer: sl.IAFSqueeze) -> None:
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


def _avgpool_to_sumpool(layers: list[nn.Module]) -> list[nn.Module]:
    """AvgPool2d(k) -> SumPool2d(k), next weight layer / k^2 (in place on the copies)."""
    layers = list(layers)
    for i, layer in enumerate(layers):
        if not isinstance(layer, nn.AvgPool2d):
            continue
        kernel = _pair(layer.kernel_size)
        stride = _pair(layer.stride if layer.stride is not None else layer.kernel_size)
        if (
            stride != kernel
            or _pair(layer.padding) != (0, 0)
            or layer.ceil_mode
            or layer.divisor_override is not None
        ):
            raise ValueError(
                f"AvgPool2d at layer {i} (kernel {kernel}, stride {stride}, padding "
                f"{layer.padding}, ceil_mode {layer.ceil_mode}) has no exact sum-pooling form; only "
                "non-overlapping unpadded pooling does. Pass sum_pool=False to keep AvgPool2d."
            )
        nxt = next(
            (j for j in range(i + 1, len(layers)) if not isinstance(layers[j], nn.Flatten)), None
        )
        if nxt is None or not isinstance(layers[nxt], _WEIGHT_LAYERS):
            after = "nothing" if nxt is None else type(layers[nxt]).__name__
            raise ValueError(
                f"AvgPool2d at layer {i} is followed by {after}, not by a weight layer that can "
                "absorb its 1/k^2 exactly; pass sum_pool=False to keep AvgPool2d."
            )
        layers[i] = sl.SumPool2d(kernel_size=kernel, stride=kernel)
        layers[nxt].weight.div_(kernel[0] * kernel[1])
    return layers


# ---------------------------------------------------------------------- policy swap and CR
def _value_module_slot(policy: TensorDictModuleBase) -> TensorDictModule:
    qvalue = [m for m in policy.modules() if isinstance(m, QValueModule)]
    if len(qvalue) != 1:
        raise ValueError(
            f"Expected a policy with exactly one QValueModule (a torchrl QValueActor, possibly "
            f"inside a TensorDictSequential with exploration), found {len(qvalue)}."
        )
    key = qvalue[0].action_value_key
    slots = [
        m
        for m in policy.modules()
        if isinstance(m, TensorDictModule)
        and not isinstance(m, (TensorDictSequential, QValueModule))
        and key in m.out_keys
    ]
    if len(slots) != 1:
        raise ValueError(
            f"Expected exactly one TensorDictModule writing the action values {key!r} in front of "
            f"the QValueModule, found {len(slots)}."
        )
    return slots[0]


def to_spiking_policy(
    policy: TensorDictModuleBase, snn: SpikingQNet | None = None, **snn_kwargs
) -> TensorDictModuleBase:
    """A copy of a Q-value policy whose value network is replaced by its spiking version.

    The policy is a torchrl ``QValueActor`` (a ``SafeSequential`` of a ``TensorDictModule``
    around the Q-network and a ``QValueModule``), or any tensordict module containing one (e.g.
    with an exploration module). Keys, specs and action selection are kept, so every tool that
    runs the ANN policy runs the returned one.

    Args:
        policy: the trained ANN policy (left unchanged).
        snn: a ready :class:`SpikingQNet` (used as is, not copied); when omitted, it is converted
            from the policy's Q-network with ``SpikingQNet.from_ann(net, **snn_kwargs)``.
        **snn_kwargs: ``timesteps``, ``first_layer_scale``, ``spike_mode``, ``readout``, ...

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from torchrl.modules import QValueActor
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> actor = QValueActor(PaperQNet(5, 5, bias=False), in_keys=["observation"],
        ...                     spec=Categorical(5))
        >>> spiking = to_spiking_policy(actor, timesteps=4, first_layer_scale=7.0)
        >>> td = spiking(TensorDict({"observation": torch.zeros(8, 5, 16, 16)}, [8]))
        >>> td["action"].shape
        torch.Size([8])
    """
    if snn is not None and snn_kwargs:
        raise ValueError(
            f"Pass either a converted snn or conversion options, not both (got {sorted(snn_kwargs)})."
        )
    if snn is not None and not isinstance(snn, SpikingQNet):
        raise TypeError(f"snn must be a SpikingQNet, got {type(snn).__name__}")
    slot = _value_module_slot(policy)
    ann = slot.module
    if snn is None:
        snn = SpikingQNet.from_ann(ann, **snn_kwargs)
    # Copy everything but the Q-network: the memo maps it straight to the SNN.
    spiking_policy = copy.deepcopy(policy, memo={id(ann): snn})
    return spiking_policy


def decision_agreement(
    reference: torch.Tensor, candidate: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-decision ``(agree, tied, silent)`` masks of a candidate against a reference.

    The rule of every conversion rate in the package: the candidate agrees when its best value
    is **unique** and sits at the reference's greedy action. A tie at the top, all-zero outputs
    (a "silent" SNN, no output spike) included, is a disagreement: ``argmax`` would pick the
    lowest tied index, and a CR counting that would measure how often the reference's best
    action happens to be action 0. The reference's action is its ``argmax`` (the distillation
    label). Integer inputs are actions (never tied).

    Args:
        reference: Q-values ``[..., A]`` or actions ``[...]``.
        candidate: Q-values ``[..., A]`` or actions ``[...]``, same leading shape.

    Examples:
        >>> import torch
        >>> ref = torch.tensor([[0.1, 0.9], [0.8, 0.2], [0.8, 0.2]])
        >>> agree, tied, silent = decision_agreement(ref, torch.tensor([[0., 2.], [0., 0.], [1., 1.]]))
        >>> agree.tolist(), tied.tolist(), silent.tolist()
        ([True, False, False], [False, True, True], [False, True, False])
    """
    ref = reference.argmax(-1) if torch.is_floating_point(reference) else reference
    if torch.is_floating_point(candidate):
        top = candidate.max(-1, keepdim=True).values
        tied = (candidate == top).sum(-1) > 1
        silent = (candidate == 0).all(-1)
        cand = candidate.argmax(-1)
    else:
        cand = candidate
        tied = silent = torch.zeros(cand.shape, dtype=torch.bool, device=cand.device)
    if ref.shape != cand.shape:
        raise ValueError(
            f"reference and candidate decide over different shapes: {tuple(ref.shape)} vs "
            f"{tuple(cand.shape)}; pass Q-values [..., A] or actions [...] for the same states."
        )
    return (ref.to(cand.device) == cand) & ~tied, tied, silent


def conversion_stats(
    ann: nn.Module,
    snn: nn.Module,
    states: torch.Tensor | TensorDictBase,
    batch_size: int = 1024,
    *,
    key: NestedKey = "observation",
) -> dict[str, float]:
    """The paper's CR with the fractions that qualify it: ``cr``, ``tied_fraction`` (the
    SNN's top output shared by two or more actions, silent ones included), ``silent_fraction``
    (all outputs zero) and ``states``. Ties are misses (:func:`decision_agreement`).

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(5, 5, bias=False)
        >>> stats = conversion_stats(ann, ann, torch.rand(8, 5, 16, 16) < 0.05)
        >>> stats["cr"], stats["tied_fraction"]
        (1.0, 0.0)
    """
    if isinstance(states, TensorDictBase):
        states = states.get(key)
    if not isinstance(states, torch.Tensor):
        raise TypeError(f"states must be a tensor or a tensordict, got {type(states).__name__}")
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    nd = next((m._event_ndim for m in (snn, ann) if isinstance(m, SpikingQNet)), 3)
    if states.dim() < nd:
        raise ValueError(f"states must be [..., C, H, W], got shape {tuple(states.shape)}")
    flat = states.reshape(-1, *states.shape[states.dim() - nd :])
    if flat.shape[0] == 0:
        raise ValueError("conversion_rate needs at least one state.")
    device = next((p.device for p in ann.parameters()), flat.device)
    agree = tied = silent = 0
    with torch.no_grad():
        for chunk in flat.split(int(batch_size)):
            dtype = chunk.dtype if chunk.is_floating_point() else torch.get_default_dtype()
            chunk = chunk.to(device, dtype)  # binary planes may be stored as bool / uint8
            a, t, z = decision_agreement(ann(chunk), snn(chunk))
            agree, tied, silent = agree + int(a.sum()), tied + int(t.sum()), silent + int(z.sum())
    n = flat.shape[0]
    return {"cr": agree / n, "tied_fraction": tied / n, "silent_fraction": silent / n, "states": n}


def conversion_rate(
    ann: nn.Module,
    snn: nn.Module,
    states: torch.Tensor | TensorDictBase,
    batch_size: int = 1024,
    *,
    key: NestedKey = "observation",
) -> float:
    """The paper's CR: fraction of states where the SNN's greedy action equals the ANN's.

    Both networks see the same states (``[..., C, H, W]``, any leading dims, bool or float) in
    batches of ``batch_size``, on the ANN's device. A tie at the top of the SNN's outputs
    (including all-zero outputs) counts as a miss (:func:`decision_agreement`); report
    :func:`conversion_stats`' ``tied_fraction`` next to it.

    Args:
        ann: the reference network (any ``[..., C, H, W] -> [..., A]`` module).
        snn: the candidate (a :class:`SpikingQNet`, or another ANN).
        states: a tensor of states, or a tensordict holding them under ``key``.
        batch_size: states per forward pass.
        key: the observation entry when ``states`` is a tensordict.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(5, 5, bias=False)
        >>> conversion_rate(ann, ann, torch.rand(64, 5, 16, 16) < 0.05)
        1.0
    """
    return conversion_stats(ann, snn, states, batch_size, key=key)["cr"]
