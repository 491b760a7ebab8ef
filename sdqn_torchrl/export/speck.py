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

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn

from sdqn_torchrl.export._sinabs_backend import (
    build_chip_layers,
    core_constraints,
    dynapcnn_submodule,
)
from sdqn_torchrl.export.chip_network import prepare_chip_network
from sdqn_torchrl.export.speck_limits import (
    CONSTRAINTS_SOURCE,
    SPECK_DATASHEET_LIMITS,
    SpeckCore,
    SpeckLayer,
    assign_cores,
    fmt_cores,
    fmt_hw,
    fmt_ki,
    fmt_shape,
    layer_limit_issues,
    memory_issue,
)
from sdqn_torchrl.snn.sequence import as_sinabs_sequential, pair

__all__ = ["SpeckReport", "speck_report"]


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
    sources: str = CONSTRAINTS_SOURCE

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
            f"Input {fmt_shape(self.input_shape)}. Limits from {self.sources}; "
            f"input <= {fmt_hw(SPECK_DATASHEET_LIMITS['max_input_size'])}, output maps <= "
            f"{fmt_hw(SPECK_DATASHEET_LIMITS['max_output_feature_size'])}, padding <= "
            f"{SPECK_DATASHEET_LIMITS['max_padding']}, fan-out <= {SPECK_DATASHEET_LIMITS['max_fanout']} "
            "from the samna documentation.",
            "",
            "| layer | module | operation | input | neurons | sum pool | kernel mem (Ki) | "
            "neuron mem (Ki) | fits cores | core | status |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for layer in self.layers:
            lines.append(
                f"| {layer.index + 1} | {layer.module} | {layer.operation} | {fmt_shape(layer.in_shape)} | "
                f"{fmt_shape(layer.neuron_shape)} | {','.join(str(p) for p in layer.pooling)} | "
                f"{fmt_ki(layer.kernel_memory)} | {fmt_ki(layer.neuron_memory)} | "
                f"{fmt_cores(layer.candidate_cores)} | {'-' if layer.core is None else layer.core} | "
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
                f"| {core.index} | {fmt_ki(core.kernel_memory)} | {fmt_ki(core.neuron_memory)} | "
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


def _weight_layer_names(snn: nn.Module) -> list[tuple[str, nn.Module]]:
    seq = as_sinabs_sequential(snn)
    return [(name, m) for name, m in seq.named_children() if isinstance(m, (nn.Conv2d, nn.Linear))]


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
        operation = f"Conv2d {conv.in_channels}->{conv.out_channels} {fmt_hw(conv.kernel_size)}"
        if pair(conv.stride) != (1, 1):
            operation += f" stride {fmt_hw(conv.stride)}"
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
        layer.issues = layer_limit_issues(layer)
        if not layer.candidate_cores:
            layer.issues.append(memory_issue(layer, cores))
        if conv.bias is not None and bool(torch.any(conv.bias != 0)):
            warnings.append(
                f"Layer {layer.index + 1} has biases: on Speck they act as a constant leak and need "
                "extra synchronisation (slower, more static power); the paper removes them "
                "(PaperQNet(bias=False))."
            )
        layers.append(layer)
    assignment, mapping_errors = assign_cores(layers, len(cores))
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
