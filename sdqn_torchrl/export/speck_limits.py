"""Speck's per-core limits and the checks of one chip layer against them, with the fix to apply.

The nine cores' memory sizes come from sinabs (``DynapcnnConfigBuilder.get_constraints``), the
kernel-size / channel / stride / pooling limits from ``sinabs.validate_memory_speck.ValidateMapping``;
limits sinabs does not encode (input and output map sizes, padding, fan-out) come from SynSense's
samna documentation (:data:`SPECK_DATASHEET_LIMITS`). :func:`~sdqn_torchrl.export.speck_report`
builds the report from these checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from sinabs.validate_memory_speck import ValidateMapping

from sdqn_torchrl.export._sinabs_backend import dynapcnn_submodule

__all__ = ["SPECK_DATASHEET_LIMITS", "SpeckCore", "SpeckLayer"]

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

CONSTRAINTS_SOURCE = (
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


def fmt_shape(shape: Sequence[int]) -> str:
    return "x".join(str(int(s)) for s in shape)


def fmt_hw(hw: Sequence[int]) -> str:
    return f"{hw[0]}x{hw[1]}"


def fmt_ki(entries: float) -> str:
    return f"{entries / 1024:.4g}"


def fmt_cores(cores: Sequence[int]) -> str:
    return ",".join(str(c) for c in cores) if cores else "none"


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


def memory_issue(layer: SpeckLayer, cores: Sequence[SpeckCore]) -> str:
    name = f"Layer {layer.index + 1} ({layer.operation}, module {layer.module!r})"
    kernel_max = max(c.kernel_memory for c in cores)
    neuron_max = max(c.neuron_memory for c in cores)
    where_k = fmt_cores([c.index for c in cores if c.kernel_memory == kernel_max])
    where_n = fmt_cores([c.index for c in cores if c.neuron_memory == neuron_max])
    if layer.kernel_memory > kernel_max:
        limit = (
            f"its kernel memory {fmt_ki(layer.kernel_memory)} Ki exceeds the largest core kernel memory "
            f"({fmt_ki(kernel_max)} Ki, cores {where_k})"
        )
    elif layer.neuron_memory > neuron_max:
        limit = (
            f"its neuron memory {fmt_ki(layer.neuron_memory)} Ki exceeds the largest core neuron memory "
            f"({fmt_ki(neuron_max)} Ki, cores {where_n})"
        )
    elif layer.bias_memory > max(c.bias_memory for c in cores):
        limit = f"its {layer.bias_memory} biases exceed the core bias memory"
    else:
        big = [c for c in cores if c.kernel_memory >= layer.kernel_memory]
        limit = (
            f"no core has both {fmt_ki(layer.kernel_memory)} Ki kernel and {fmt_ki(layer.neuron_memory)} Ki "
            f"neuron memory (cores {fmt_cores([c.index for c in big])} have the kernel memory but at most "
            f"{fmt_ki(max(c.neuron_memory for c in big))} Ki neuron memory)"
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


def layer_limit_issues(layer: SpeckLayer) -> list[str]:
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
            f"{name}: input {h_in}x{w_in} exceeds the core input limit {fmt_hw(limits['max_input_size'])} "
            "(samna docs). Fix: a smaller grid or a stride/pooling earlier."
        )
    _, h_out, w_out = layer.neuron_shape
    if h_out > limits["max_output_feature_size"][0] or w_out > limits["max_output_feature_size"][1]:
        issues.append(
            f"{name}: output map {h_out}x{w_out} exceeds {fmt_hw(limits['max_output_feature_size'])} "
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


def assign_cores(layers: list[SpeckLayer], n_cores: int) -> tuple[dict[int, int], list[str]]:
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
                f"{fmt_cores(layer.candidate_cores)} but all are taken ({taken}): too many layers need the "
                "same large cores. Fix: shrink this layer or one of those so that it fits a smaller core."
            )
    return assignment, errors
