"""Spiking Q-network: a trained ANN converted to integrate-and-fire neurons, with its interface.

A decision integrates ``T`` time steps over which the binary observation is presented unchanged.
The per-action value is the output spike count over ``T`` (or the output layer's membrane
potential over ``T``); the greedy action is its argmax. :class:`SpikingQNet` keeps the ANN's
interface (``[..., C, H, W] -> [..., num_actions]``), so it replaces the ANN inside a
``QValueActor`` (:func:`~sdqn_torchrl.snn.to_spiking_policy`) and every evaluation tool runs it
unchanged.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import sinabs.layers as sl
import torch
from torch import nn

from sdqn_torchrl.snn.conversion import (
    READOUTS,
    SPIKE_MODES,
    check_choice,
    check_timesteps,
    convert_ann,
    event_ndim,
)
from sdqn_torchrl.snn.fast_engine import check_fast_layer, forward_fast, time_sum
from sdqn_torchrl.snn.sequence import WEIGHT_LAYERS, flatten_sequential

__all__ = ["SpikingQNet"]

_SNN_LAYERS = (nn.Conv2d, nn.Linear, sl.IAFSqueeze, sl.SumPool2d, nn.AvgPool2d, nn.Flatten)
_ENGINES = ("fast", "sinabs")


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
        >>> from sdqn_torchrl.modules import PaperQNet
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
        self.spiking_net = nn.Sequential(*flatten_sequential(spiking_net))
        layers = list(self.spiking_net)
        for i, layer in enumerate(layers):
            if not isinstance(layer, _SNN_LAYERS):
                raise ValueError(
                    f"spiking_net layer {i} is {type(layer).__name__}; SpikingQNet runs Conv2d, "
                    "Linear, IAFSqueeze, SumPool2d, AvgPool2d and Flatten layers only."
                )
        if not any(isinstance(m, sl.IAFSqueeze) for m in layers):
            raise ValueError("spiking_net has no IAFSqueeze layer: it is not a converted network.")
        self.readout = check_choice("readout", readout, READOUTS)
        last = next(m for m in reversed(layers) if not isinstance(m, nn.Flatten))
        if readout == "spikes" and not isinstance(last, sl.IAFSqueeze):
            raise ValueError(
                f"readout='spikes' needs a spiking output layer, but spiking_net ends in "
                f"{type(last).__name__}; convert with SpikingQNet.from_ann(..., readout='spikes') "
                "or use readout='membrane'."
            )
        if readout == "membrane" and not isinstance(last, WEIGHT_LAYERS):
            raise ValueError(
                f"readout='membrane' reads the last weight layer's current, but spiking_net ends in "
                f"{type(last).__name__}; use readout='spikes'."
            )
        self._event_ndim = event_ndim(layers)
        first = next(m for m in layers if isinstance(m, WEIGHT_LAYERS))
        last_weight = next(m for m in reversed(layers) if isinstance(m, WEIGHT_LAYERS))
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
        check_choice("engine", engine, _ENGINES)
        converted = convert_ann(
            ann,
            timesteps,
            first_layer_scale,
            spike_mode,
            readout,
            drop_bias,
            threshold,
            min_v_mem=min_v_mem,
            sum_pool=sum_pool,
        )
        grid = getattr(ann, "grid_shape", None)
        snn = cls(
            converted,
            timesteps,
            readout=readout,
            engine=engine,
            chunk_size=chunk_size,
            first_layer_scale=float(first_layer_scale),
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
        value = check_timesteps(value)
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
        check_choice("engine", value, _ENGINES)
        if value == "fast":
            for i, layer in enumerate(self.spiking_net):
                if isinstance(layer, sl.IAFSqueeze):
                    check_fast_layer(i, layer)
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
                steps = self.timesteps
                parts = [forward_fast(self.spiking_net, c, steps) for c in flat.split(size)]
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
        return time_sum(out[:, t] for t in range(steps)) / steps
