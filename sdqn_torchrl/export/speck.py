"""Speck compatibility report: layer-to-core mapping and per-core memory, without samna.

Everything the chip's limits depend on is computed by sinabs' Speck backend: the layer graph and
sum-pooling consolidation (``GraphExtractor``), each layer's kernel / neuron / bias memory
(``DynapcnnLayer.memory_summary``), the nine cores' memory sizes
(``DynapcnnConfigBuilder.get_constraints``), which cores a layer fits (``mapping.find_chip_layers``),
the layer-to-core assignment (sinabs' Edmonds max-flow, ``mapping.make_flow_graph`` / ``edmonds``)
and kernel-size / channel / stride / pooling limits (``sinabs.validate_memory_speck.ValidateMapping``).
Limits sinabs does not encode (input and output map sizes, padding, fan-out) come from SynSense's
samna documentation and are labelled as such in the report.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import sinabs.layers as sl
import torch
from sinabs.validate_memory_speck import ValidateMapping
from torch import nn

from sdqn_torchrl.export._sinabs_backend import (
    ChipLayers,
    build_chip_layers,
    core_constraints,
    dynapcnn_submodule,
)
from sdqn_torchrl.snn.sequence import (
    WEIGHT_LAYERS,
    as_sinabs_sequential,
    infer_input_shape,
    infer_num_timesteps,
    module_device,
    pair,
)

__all__ = [
    "SPECK_DATASHEET_LIMITS",
    "SpeckCore",
    "SpeckLayer",
    "SpeckReport",
    "chip_layers",
    "prepare_chip_network",
    "speck_report",
    "with_spiking_readout",
]

#: Limits of a Speck CNN core that sinabs does not encode, with their source.
SPECK_DATASHEET_LIMITS: dict[str, Any] = {
    "max_input_size": (128, 128),
    "max_output_feature_size": (64, 64),
    "max_padding": 7,
    "max_fanout": 2,
    "source": (
        "SynSense samna documentation, Speck series CNN layer key features "
        "(https://synsense-sys-int.gitlab.io/samna/models/speckSeries/speck2b.html); "
        "speck2e/speck2f use the same DYNAP-CNN core"
    ),
}

_CONSTRAINTS_SOURCE = (
    "sinabs DynapcnnConfigBuilder.get_constraints (speck2e/speck2f), DynapcnnLayer.memory_summary, "
    "sinabs.validate_memory_speck.ValidateMapping"
)


@dataclass
class SpeckCore:
    """One core's memory, in entries (1 Ki = 1024)."""

    index: int
    kernel_memory: int
    neuron_memory: int
    bias_memory: int


@dataclass
class SpeckLayer:
    """One chip layer (conv -> IAF -> sum pooling) and how it fits.

    ``index`` is sinabs' 0-based DynapcnnLayer index; the paper numbers layers from 1
    (``index + 1``).
    """

    index: int
    module: str
    operation: str
    in_shape: tuple[int, int, int]
    neuron_shape: tuple[int, int, int]
    kernel_size: tuple[int, int]
    stride: tuple[int, int]
    padding: tuple[int, int]
    pooling: list[int]
    destinations: list[int]
    kernel_memory: int
    neuron_memory: int
    bias_memory: int
    candidate_cores: list[int]
    core: int | None = None
    issues: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.issues and self.core is not None


@dataclass
class SpeckReport:
    """Whether a spiking network fits Speck, layer by layer, and what to change if it does not.

    Attributes:
        input_shape: ``(C, H, W)`` of one state.
        layers: one :class:`SpeckLayer` per chip layer.
        cores: the chip's nine cores.
        mapping: ``{layer index: core}`` when every layer got a core, else ``None``.
        errors: failures, each naming the layer, the limit and the fix.
        warnings: accepted but discouraged features (biases).
        notes: what was done to the network before mapping (e.g. a spiking readout appended).
    """

    input_shape: tuple[int, int, int]
    layers: list[SpeckLayer]
    cores: list[SpeckCore]
    mapping: dict[int, int] | None
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    device: str = "speck2e / speck2f"
    sources: str = _CONSTRAINTS_SOURCE

    @property
    def passed(self) -> bool:
        """True when every layer fits and has its own core."""
        return not self.errors and self.mapping is not None

    @property
    def verdict(self) -> str:
        return "PASS" if self.passed else "FAIL"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (tuples become lists)."""
        out = asdict(self)
        out["passed"] = self.passed
        out["verdict"] = self.verdict
        out["datasheet_limits"] = {
            k: list(v) if isinstance(v, tuple) else v for k, v in SPECK_DATASHEET_LIMITS.items()
        }
        if self.mapping is not None:
            out["mapping"] = {str(k): v for k, v in self.mapping.items()}
        return _jsonable(out)

    def to_markdown(self) -> str:
        """Markdown summary: verdict, per-layer table, per-core table, failures with fixes."""
        used = len(self.mapping) if self.mapping else 0
        lines = [
            f"### Speck compatibility ({self.device}): **{self.verdict}**"
            + (f" ({used} layers on {len(self.cores)} cores)" if self.passed else ""),
            "",
            f"Input {_shape(self.input_shape)}. Limits from {self.sources}; "
            f"input <= {_hw(SPECK_DATASHEET_LIMITS['max_input_size'])}, output maps <= "
            f"{_hw(SPECK_DATASHEET_LIMITS['max_output_feature_size'])}, padding <= "
            f"{SPECK_DATASHEET_LIMITS['max_padding']}, fan-out <= {SPECK_DATASHEET_LIMITS['max_fanout']} "
            "from the samna documentation.",
            "",
            "| layer | module | operation | input | neurons | sum pool | kernel mem (Ki) | "
            "neuron mem (Ki) | fits cores | core | status |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for layer in self.layers:
            lines.append(
                f"| {layer.index + 1} | {layer.module} | {layer.operation} | {_shape(layer.in_shape)} | "
                f"{_shape(layer.neuron_shape)} | {','.join(str(p) for p in layer.pooling)} | "
                f"{_ki(layer.kernel_memory)} | {_ki(layer.neuron_memory)} | "
                f"{_cores(layer.candidate_cores)} | {'-' if layer.core is None else layer.core} | "
                f"{'ok' if layer.ok else 'FAIL'} |"
            )
        lines += [
            "",
            "| core | kernel mem (Ki) | neuron mem (Ki) | bias mem | layer |",
            "|---|---|---|---|---|",
        ]
        owner = {core: idx for idx, core in (self.mapping or {}).items()}
        for core in self.cores:
            user = owner.get(core.index)
            lines.append(
                f"| {core.index} | {_ki(core.kernel_memory)} | {_ki(core.neuron_memory)} | "
                f"{core.bias_memory} | {'-' if user is None else user + 1} |"
            )
        for title, items in (
            ("Failures", self.errors),
            ("Warnings", self.warnings),
            ("Notes", self.notes),
        ):
            if items:
                lines += ["", f"**{title}**", ""] + [f"- {item}" for item in items]
        return "\n".join(lines)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    return value


def _shape(shape: Sequence[int]) -> str:
    return "x".join(str(int(s)) for s in shape)


def _hw(hw: Sequence[int]) -> str:
    return f"{hw[0]}x{hw[1]}"


def _ki(entries: float) -> str:
    return f"{entries / 1024:.4g}"


def _cores(cores: Sequence[int]) -> str:
    return ",".join(str(c) for c in cores) if cores else "none"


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
        (i for i, m in enumerate(modules) if isinstance(m, WEIGHT_LAYERS)), default=-1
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
    ).to(module_device(seq))
    return nn.Sequential(*modules, readout), True


def prepare_chip_network(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    spiking_readout: bool = True,
) -> tuple[nn.Sequential, tuple[int, int, int], int, list[str]]:
    """Deep copy of ``snn``'s sinabs sequence as the chip will run it, plus its shape and T.

    Returns:
        ``(sequential, input_shape, num_timesteps, notes)``; the notes say what was changed.
    """
    seq = as_sinabs_sequential(snn)
    shape = infer_input_shape(snn, input_shape)
    steps = infer_num_timesteps(snn, num_timesteps)
    notes = []
    if spiking_readout:
        seq, appended = with_spiking_readout(seq)
        if appended:
            notes.append(
                "The output layer had no spiking layer; an IAF readout was appended (every Speck core "
                "is conv -> IAF), so on chip the Q-values are output spike counts."
            )
    else:
        seq = copy.deepcopy(seq)  # sinabs traces and runs it; keep the caller's states intact
    return seq, shape, steps, notes


def chip_layers(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    discretize: bool = False,
    spiking_readout: bool = True,
) -> tuple[ChipLayers, list[str]]:
    """sinabs' chip layers for ``snn`` (built from a deep copy; ``snn`` is not modified).

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or sinabs ``nn.Sequential``.
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        discretize: quantise weights and thresholds like the chip.
        spiking_readout: append an IAF after a non-spiking output layer (the chip needs one).

    Returns:
        ``(chip layers, notes)``.
    """
    seq, shape, steps, notes = prepare_chip_network(
        snn, input_shape, num_timesteps=num_timesteps, spiking_readout=spiking_readout
    )
    return build_chip_layers(seq, shape, discretize=discretize, num_timesteps=steps), notes


def _weight_layer_names(snn: nn.Module) -> list[tuple[str, nn.Module]]:
    seq = as_sinabs_sequential(snn)
    return [(name, m) for name, m in seq.named_children() if isinstance(m, (nn.Conv2d, nn.Linear))]


def _memory(
    c_in: int, c_out: int, kernel: tuple[int, int], stride, padding, in_hw
) -> tuple[float, float]:
    """sinabs' kernel and neuron memory of a hypothetical layer (for "what to change")."""
    check = ValidateMapping(c_in, c_out, kernel, stride, padding, list(in_hw))
    return float(check.calculate_kernel_memory()), float(check.calculate_neuron_memory())


def _fits_some_core(kernel: float, neuron: float, bias: int, cores: Sequence[SpeckCore]) -> bool:
    return any(
        kernel <= c.kernel_memory and neuron <= c.neuron_memory and bias <= c.bias_memory
        for c in cores
    )


def _memory_issue(layer: SpeckLayer, cores: Sequence[SpeckCore]) -> str:
    name = f"Layer {layer.index + 1} ({layer.operation}, module {layer.module!r})"
    kernel_max = max(c.kernel_memory for c in cores)
    neuron_max = max(c.neuron_memory for c in cores)
    where_k = _cores([c.index for c in cores if c.kernel_memory == kernel_max])
    where_n = _cores([c.index for c in cores if c.neuron_memory == neuron_max])
    if layer.kernel_memory > kernel_max:
        limit = (
            f"its kernel memory {_ki(layer.kernel_memory)} Ki exceeds the largest core kernel memory "
            f"({_ki(kernel_max)} Ki, cores {where_k})"
        )
    elif layer.neuron_memory > neuron_max:
        limit = (
            f"its neuron memory {_ki(layer.neuron_memory)} Ki exceeds the largest core neuron memory "
            f"({_ki(neuron_max)} Ki, cores {where_n})"
        )
    elif layer.bias_memory > max(c.bias_memory for c in cores):
        limit = f"its {layer.bias_memory} biases exceed the core bias memory"
    else:
        big = [c for c in cores if c.kernel_memory >= layer.kernel_memory]
        limit = (
            f"no core has both {_ki(layer.kernel_memory)} Ki kernel and {_ki(layer.neuron_memory)} Ki "
            f"neuron memory (cores {_cores([c.index for c in big])} have the kernel memory but at most "
            f"{_ki(max(c.neuron_memory for c in big))} Ki neuron memory)"
        )
    c_out, c_in = layer.neuron_shape[0], layer.in_shape[0]
    in_hw = layer.in_shape[1:]
    fixes = []
    bias = layer.bias_memory
    best_out = next(
        (
            c
            for c in range(c_out - 1, 0, -1)
            if _fits_some_core(
                *_memory(c_in, c, layer.kernel_size, layer.stride, layer.padding, in_hw),
                min(bias, c),
                cores,
            )
        ),
        None,
    )
    if best_out is not None:
        fixes.append(f"reduce its output channels from {c_out} to at most {best_out}")
    best_in = next(
        (
            c
            for c in range(c_in - 1, 0, -1)
            if _fits_some_core(
                *_memory(c, c_out, layer.kernel_size, layer.stride, layer.padding, in_hw),
                bias,
                cores,
            )
        ),
        None,
    )
    if best_in is not None:
        fixes.append(
            f"reduce its input channels (the previous layer's output channels) from {c_in} to at most "
            f"{best_in}"
        )
    if layer.neuron_memory > neuron_max:
        fixes.append("shrink its output map (a stride or a pooling before it)")
    if not fixes:
        fixes.append("split it or make it smaller: no channel count fits")
    return (
        f"{name} cannot be placed on any core: {limit}. Kernel memory = c_in * 2^(ceil(log2(kx*ky)) + "
        f"ceil(log2(c_out))), neuron memory = c_out * 2^(ceil(log2 h) + ceil(log2 w)). Fix: "
        + "; or ".join(fixes)
        + "."
    )


def _layer_limit_issues(layer: SpeckLayer) -> list[str]:
    name = f"Layer {layer.index + 1} ({layer.operation}, module {layer.module!r})"
    issues = []
    c_in, h_in, w_in = layer.in_shape
    try:
        ValidateMapping(
            c_in,
            layer.neuron_shape[0],
            layer.kernel_size,
            layer.stride,
            layer.padding,
            [h_in, w_in],
        )
    except Exception as err:  # sinabs raises bare Exception / Warning for each limit
        issues.append(f"{name}: {err} Fix: change this layer's kernel size, channels or stride.")
    else:
        # ValidateMapping.check_stride accepts a stride pair when either value is valid: check both.
        if any(s not in (1, 2, 4, 8) for s in layer.stride):
            issues.append(
                f"{name}: stride {layer.stride} is not in {{1, 2, 4, 8}}. Fix: use stride 1, 2, 4 or 8."
            )
    for pool in layer.pooling:
        try:
            ValidateMapping(
                layer.neuron_shape[0],
                layer.neuron_shape[0],
                (pool, pool),
                (pool, pool),
                (0, 0),
                list(layer.neuron_shape[1:]),
                conv_2d=False,
            )
        except Exception as err:
            issues.append(
                f"{name}: sum pooling {pool}x{pool} after it is not supported: {err} Fix: pool by 1, 2 "
                "or 4 (e.g. make the grid a multiple of 16 so the last pooling is 4x4)."
            )
    limits = SPECK_DATASHEET_LIMITS
    if h_in > limits["max_input_size"][0] or w_in > limits["max_input_size"][1]:
        issues.append(
            f"{name}: input {h_in}x{w_in} exceeds the core input limit {_hw(limits['max_input_size'])} "
            "(samna docs). Fix: a smaller grid or a stride/pooling earlier."
        )
    _, h_out, w_out = layer.neuron_shape
    if h_out > limits["max_output_feature_size"][0] or w_out > limits["max_output_feature_size"][1]:
        issues.append(
            f"{name}: output map {h_out}x{w_out} exceeds {_hw(limits['max_output_feature_size'])} "
            "(samna docs). Fix: stride 2 in this layer or pooling before it."
        )
    if max(layer.padding) > limits["max_padding"]:
        issues.append(
            f"{name}: padding {layer.padding} exceeds {limits['max_padding']} (samna docs). Fix: smaller "
            "padding."
        )
    if len(layer.destinations) > limits["max_fanout"]:
        issues.append(
            f"{name}: sends to {len(layer.destinations)} destinations; a core has fan-out "
            f"{limits['max_fanout']} (samna docs). Fix: fewer branches."
        )
    return issues


def _assign_cores(layers: list[SpeckLayer], n_cores: int) -> tuple[dict[int, int], list[str]]:
    """sinabs' bipartite matching (Edmonds); names the layers left without a core."""
    mapping_mod = dynapcnn_submodule("mapping")
    graph = mapping_mod.make_flow_graph([layer.candidate_cores for layer in layers], n_cores)
    graph = mapping_mod.edmonds(graph, 0, len(graph) - 1)
    offset = len(layers) + 1
    assignment: dict[int, int] = {}
    for position, layer in enumerate(layers):
        for edge in graph[position + 1]:
            if edge.flow == 1 and edge.t >= offset:
                assignment[layer.index] = edge.t - offset
    errors = []
    owner = {core: idx for idx, core in assignment.items()}
    for layer in layers:
        if layer.index not in assignment and layer.candidate_cores:
            taken = ", ".join(
                f"core {c} by layer {owner[c] + 1}" for c in layer.candidate_cores if c in owner
            )
            errors.append(
                f"Layer {layer.index + 1} ({layer.operation}, module {layer.module!r}) fits cores "
                f"{_cores(layer.candidate_cores)} but all are taken ({taken}): too many layers need the "
                "same large cores. Fix: shrink this layer or one of those so that it fits a smaller core."
            )
    return assignment, errors


def speck_report(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    spiking_readout: bool = True,
) -> SpeckReport:
    """Check that a spiking Q-network maps onto Speck (speck2e / speck2f), without samna.

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or a sinabs ``nn.Sequential`` (bias-free, AvgPool
            or SumPool allowed).
        input_shape: ``(C, H, W)`` of one state; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        spiking_readout: append an IAF after a non-spiking output layer before mapping.

    Returns:
        A :class:`SpeckReport`; ``report.passed`` is the verdict, ``report.errors`` the fixes.

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> report = speck_report(seq, input_shape=(5, 16, 16))
        >>> report.passed, report.mapping == {i: i for i in range(9)}
        (True, True)
    """
    cores = [
        SpeckCore(i, int(c.kernel_memory), int(c.neuron_memory), int(c.bias_memory))
        for i, c in enumerate(core_constraints())
    ]
    seq, shape, steps, notes = prepare_chip_network(
        snn, input_shape, num_timesteps=num_timesteps, spiking_readout=spiking_readout
    )
    try:
        chip = build_chip_layers(seq, shape, discretize=False, num_timesteps=steps)
    except Exception as err:  # sinabs' graph checks raise their own exception types
        return SpeckReport(
            input_shape=shape,
            layers=[],
            cores=cores,
            mapping=None,
            notes=notes,
            errors=[
                f"sinabs could not turn the network into Speck layers: {type(err).__name__}: {err} "
                "Fix: every weight layer must be followed by an IAF layer (optionally sum/avg pooling), "
                "pooling must have stride = kernel."
            ],
        )
    mapping_mod = dynapcnn_submodule("mapping")
    constraints = core_constraints()
    names = _weight_layer_names(seq)
    layers: list[SpeckLayer] = []
    warnings: list[str] = []
    for position, (index, dlayer) in enumerate(sorted(chip.layers.items())):
        conv = dlayer.conv_layer
        module = names[position][0] if len(names) == len(chip.layers) else "?"
        memory = dlayer.memory_summary()
        operation = f"Conv2d {conv.in_channels}->{conv.out_channels} {_hw(conv.kernel_size)}"
        if pair(conv.stride) != (1, 1):
            operation += f" stride {_hw(conv.stride)}"
        layer = SpeckLayer(
            index=int(index),
            module=module,
            operation=operation,
            in_shape=tuple(int(s) for s in dlayer.in_shape),
            neuron_shape=tuple(int(s) for s in dlayer.get_neuron_shape()),
            kernel_size=pair(conv.kernel_size),
            stride=pair(conv.stride),
            padding=pair(conv.padding),
            pooling=[pair(p)[0] for p in dlayer.pool],
            destinations=[int(d) for d in chip.destinations.get(index, [])],
            kernel_memory=int(memory["kernel"]),
            neuron_memory=int(memory["neuron"]),
            bias_memory=int(memory["bias"]),
            candidate_cores=[int(c) for c in mapping_mod.find_chip_layers(dlayer, constraints)],
        )
        layer.issues = _layer_limit_issues(layer)
        if not layer.candidate_cores:
            layer.issues.append(_memory_issue(layer, cores))
        if conv.bias is not None and bool(torch.any(conv.bias != 0)):
            warnings.append(
                f"Layer {layer.index + 1} has biases: on Speck they act as a constant leak and need "
                "extra synchronisation (slower, more static power); the paper removes them "
                "(PaperQNet(bias=False))."
            )
        layers.append(layer)
    assignment, mapping_errors = _assign_cores(layers, len(cores))
    for layer in layers:
        layer.core = assignment.get(layer.index)
    errors = [issue for layer in layers for issue in layer.issues] + mapping_errors
    complete = len(assignment) == len(layers) and len(layers) > 0
    if len(layers) > len(cores):
        errors.append(
            f"The network has {len(layers)} chip layers but Speck has {len(cores)} cores. Fix: remove "
            f"{len(layers) - len(cores)} weight layers."
        )
    return SpeckReport(
        input_shape=shape,
        layers=layers,
        cores=cores,
        mapping=dict(sorted(assignment.items())) if complete and not errors else None,
        errors=errors,
        warnings=warnings,
        notes=notes,
    )
