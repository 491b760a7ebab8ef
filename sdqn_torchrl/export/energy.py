"""Per-decision energy ESTIMATES (from operation counts) and measured CPU latency, ANN vs SNN.

Operation counts are measured in simulation: ANN multiply-accumulates from the convolution shapes,
SNN synaptic operations and spikes with ``sinabs.synopcounter.SNNAnalyzer`` averaged over a batch
of states (e.g. a trajectory dataset). Energies are those counts times per-operation constants from
the literature; they are estimates, never measurements, and are reported apart from the paper's own
hardware figures (average power x latency, Table III), which are a different quantity.
"""

from __future__ import annotations

import copy
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import sinabs
import sinabs.layers as sl
import torch
from sinabs.synopcounter import SNNAnalyzer
from torch import nn

from sdqn_torchrl.snn import (
    as_sinabs_sequential,
    infer_num_timesteps,
    run_frames,
    spiking_q_values,
)

__all__ = [
    "ENERGY_CONSTANTS",
    "PAPER_TABLE_III",
    "CONTEXT_FACTS",
    "EnergyConstant",
    "EnergyReport",
    "count_macs",
    "energy_report",
    "energy_table",
    "paper_table_iii_markdown",
]


@dataclass(frozen=True)
class EnergyConstant:
    """Energy of one operation in pJ (a ``(low, high)`` range when only a range is known)."""

    name: str
    picojoules: float | tuple[float, float]
    source: str


#: Per-operation energies used by the estimates.
ENERGY_CONSTANTS: dict[str, EnergyConstant] = {
    "fp32_mac_45nm": EnergyConstant(
        "FP32 multiply-accumulate, 45 nm",
        4.6,
        "Horowitz, 'Computing's energy problem (and what we can do about it)', ISSCC 2014 "
        "(FP32 mult 3.7 pJ + add 0.9 pJ)",
    ),
    "fp32_add_45nm": EnergyConstant(
        "FP32 add (one SNN synaptic accumulate), 45 nm",
        0.9,
        "Horowitz, ISSCC 2014",
    ),
    "loihi_synop": EnergyConstant(
        "Loihi synaptic operation",
        23.6,
        "Davies et al., 'Loihi: a neuromorphic manycore processor with on-chip learning', "
        "IEEE Micro 2018",
    ),
}

#: Published facts that give context but enter no estimate.
CONTEXT_FACTS: tuple[str, ...] = (
    "Speck processor resting power ~0.42 mW (Yao et al., Nature Communications 15, 4464, 2024).",
    "Speck latency ~3.4 us per event through 9 layers (Richter et al., 2023).",
)

#: The paper's Table III, as published: per decision, energy in mJ (average power x latency) and
#: latency in ms, measured on an RTX 4090 GPU and on Speck (SNN at T=4, k=7).
PAPER_TABLE_III: dict[int, dict[str, tuple[float, float]]] = {
    1: {"ann_gpu": (10.04, 0.13), "snn_gpu": (188.47, 2.42), "snn_speck": (0.89e-3, 0.061)},
    2: {"ann_gpu": (10.73, 0.14), "snn_gpu": (184.74, 2.44), "snn_speck": (1.53e-3, 0.079)},
    4: {"ann_gpu": (10.42, 0.13), "snn_gpu": (186.85, 2.41), "snn_speck": (1.21e-3, 0.066)},
    8: {"ann_gpu": (10.26, 0.13), "snn_gpu": (182.80, 2.44), "snn_speck": (1.95e-3, 0.068)},
}


def count_macs(model: nn.Module, input_shape: Sequence[int]) -> dict[str, int]:
    """Multiply-accumulates per decision of every Conv2d / Linear layer of ``model``.

    Counted from the layer shapes on one input: a convolution does
    ``out_elements * (in_channels / groups) * kh * kw`` MACs. Poolings, activations and biases are
    not counted (they are additions, not MACs).

    Args:
        model: the ANN (any module taking ``[1, C, H, W]``).
        input_shape: ``(C, H, W)``.

    Returns:
        ``{layer name: MACs}``.

    Examples:
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> sum(count_macs(PaperQNet(5, 5), (5, 16, 16)).values())
        8645120
    """
    counts: dict[str, int] = {}

    def hook(name):
        def record(module, args, out):
            if isinstance(module, nn.Conv2d):
                kh, kw = module.kernel_size
                per_output = (module.in_channels // module.groups) * kh * kw
                counts[name] = counts.get(name, 0) + out[0].numel() * per_output
            else:
                counts[name] = counts.get(name, 0) + out[0].numel() * module.in_features

        return record

    handles = [
        m.register_forward_hook(hook(name))
        for name, m in model.named_modules()
        if isinstance(m, (nn.Conv2d, nn.Linear))
    ]
    device = next((p.device for p in model.parameters()), torch.device("cpu"))
    try:
        with torch.no_grad():
            model(torch.zeros((1, *input_shape), device=device))
    finally:
        for handle in handles:
            handle.remove()
    return counts


def _spike_fn_name(seq: nn.Module) -> str:
    names = {
        getattr(m.spike_fn, "__name__", type(m.spike_fn).__name__)
        for m in seq.modules()
        if isinstance(m, sl.StatefulLayer) and hasattr(m, "spike_fn")
    }
    return "/".join(sorted(names)) or "?"


def _snn_counts(
    seq: nn.Sequential, states: torch.Tensor, steps: int, batch_size: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Mean synops per weight layer and spikes per spiking layer, per decision."""
    net = copy.deepcopy(seq)  # SNNAnalyzer leaves counters on the modules it hooks
    synops: dict[str, float] = {}
    spikes: dict[str, float] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # it points to sinabs.hooks
        analyzer = SNNAnalyzer(net)
        try:
            for chunk in states.split(batch_size):
                analyzer.reset()  # its accumulators need equal batch sizes: count chunk by chunk
                frames = chunk.repeat_interleave(steps, dim=0)
                with torch.no_grad():
                    run_frames(net, frames)
                stats = analyzer.get_layer_statistics(average=False)
                weight = len(chunk) / len(states)
                for name, layer in stats["parameter"].items():
                    synops[name] = synops.get(name, 0.0) + float(layer["synops"]) * weight
                for name, layer in stats["spiking"].items():
                    per_decision = float(layer["output"].sum()) / len(chunk)
                    spikes[name] = spikes.get(name, 0.0) + per_decision * weight
        finally:
            for handle in analyzer.handles:
                handle.remove()
            analyzer.handles = []
    return synops, spikes


def _time_per_decision(fn, batch: torch.Tensor, budget_s: float, min_repeats: int = 3) -> float:
    # no_grad, not inference_mode: sinabs layers would keep inference-mode state buffers, which
    # later in-place resets outside inference mode reject.
    with torch.no_grad():
        fn(batch)  # warm-up
        repeats, start = 0, time.perf_counter()
        while repeats < min_repeats or time.perf_counter() - start < budget_s:
            fn(batch)
            repeats += 1
        elapsed = time.perf_counter() - start
    return 1e3 * elapsed / (repeats * len(batch))


@dataclass
class EnergyReport:
    """Operation counts, energy estimates and measured latency per decision.

    All energies derived here are ESTIMATES (operation counts x constants from
    :data:`ENERGY_CONSTANTS`); latency is measured on this machine. The paper's hardware figures
    are kept apart in :data:`PAPER_TABLE_III`.
    """

    label: str
    num_states: int
    num_timesteps: int
    spike_fn: str
    ann_macs: int
    ann_macs_per_layer: dict[str, int]
    snn_synops: float
    snn_synops_per_layer: dict[str, float]
    snn_spikes: float
    snn_spikes_per_layer: dict[str, float]
    input_events: float
    latency_ms: dict[str, dict[int, float]] = field(default_factory=dict)
    latency_device: str = "cpu"
    latency_threads: int = 1
    constants: dict[str, EnergyConstant] = field(default_factory=lambda: dict(ENERGY_CONSTANTS))

    def estimates(self) -> list[dict[str, Any]]:
        """Estimated energy per decision in uJ, one row per basis (ranges as ``(low, high)``)."""
        c = self.constants

        def energy(count: float, pj):
            if isinstance(pj, tuple):
                return (count * pj[0] * 1e-6, count * pj[1] * 1e-6)
            return count * pj * 1e-6

        mac, add = c["fp32_mac_45nm"], c["fp32_add_45nm"]
        loihi = c["loihi_synop"]
        return [
            {
                "model": "ANN",
                "basis": f"45 nm: MACs x {mac.picojoules} pJ",
                "estimated_uJ": energy(self.ann_macs, mac.picojoules),
            },
            {
                "model": "SNN",
                "basis": f"45 nm: synops x {add.picojoules} pJ",
                "estimated_uJ": energy(self.snn_synops, add.picojoules),
            },
            {
                "model": "SNN on Loihi",
                "basis": f"synops x {loihi.picojoules} pJ",
                "estimated_uJ": energy(self.snn_synops, loihi.picojoules),
            },
        ]

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["constants"] = {k: asdict(v) for k, v in self.constants.items()}
        out["estimates"] = self.estimates()
        out["latency_ms"] = {
            model: {str(b): ms for b, ms in per.items()} for model, per in self.latency_ms.items()
        }
        out["label_note"] = "energies are ESTIMATES from operation counts; latency is measured"
        return out

    def to_markdown(self, include_paper: bool = True) -> str:
        """Counts, estimates, measured latency, constants with sources; the paper's table apart."""
        title = f" ({self.label})" if self.label else ""
        lines = [
            f"### Energy per decision{title}: ESTIMATES from operation counts, not measurements",
            "",
            f"Counts simulated on {self.num_states} states, T = {self.num_timesteps}, "
            f"spike function {self.spike_fn}.",
            "",
            "| quantity (per decision) | count |",
            "|---|---|",
            f"| ANN multiply-accumulates | {self.ann_macs:,} |",
            f"| SNN synaptic operations | {self.snn_synops:,.0f} |",
            f"| SNN spikes | {self.snn_spikes:,.0f} |",
            f"| input events (state ones x T) | {self.input_events:,.1f} |",
            "",
            "| model | basis | estimated energy (uJ) |",
            "|---|---|---|",
        ]
        for row in self.estimates():
            lines.append(f"| {row['model']} | {row['basis']} | {_uj(row['estimated_uJ'])} |")
        if self.latency_ms:
            batches = sorted({b for per in self.latency_ms.values() for b in per})
            lines += [
                "",
                f"Measured latency on this machine ({self.latency_device}, {self.latency_threads} "
                "thread(s)), ms per decision:",
                "",
                "| model | " + " | ".join(f"batch {b}" for b in batches) + " |",
                "|---|" + "---|" * len(batches),
            ]
            names = {"ann": "ANN (PyTorch)", "snn": f"SNN (sinabs, T = {self.num_timesteps})"}
            for model, per in self.latency_ms.items():
                cells = " | ".join(f"{per[b]:.3g}" if b in per else "-" for b in batches)
                lines.append(f"| {names.get(model, model)} | {cells} |")
        lines += ["", "Constants and sources:", ""]
        lines += [
            f"- {c.name}: {_pj(c.picojoules)} pJ, {c.source}." for c in self.constants.values()
        ]
        lines += [f"- {fact}" for fact in CONTEXT_FACTS]
        if include_paper:
            lines += ["", paper_table_iii_markdown()]
        return "\n".join(lines)


def _uj(value) -> str:
    if isinstance(value, tuple):
        return f"{value[0]:.3g} - {value[1]:.3g}"
    return f"{value:.3g}"


def _pj(value) -> str:
    return f"{value[0]:g}-{value[1]:g}" if isinstance(value, tuple) else f"{value:g}"


def paper_table_iii_markdown() -> str:
    """The paper's Table III as published (hardware measurements, power x latency)."""
    lines = [
        "Paper, Table III, as published: MEASURED on hardware by the authors (energy = average "
        "power x latency, per decision). A different quantity from the estimates above; do not "
        "compare them column by column.",
        "",
        "| AGVs | ANN GPU energy (mJ) | ANN GPU latency (ms) | SNN GPU energy (mJ) | "
        "SNN GPU latency (ms) | SNN Speck energy (mJ) | SNN Speck latency (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for agvs, row in PAPER_TABLE_III.items():
        cells = []
        for key in ("ann_gpu", "snn_gpu", "snn_speck"):
            energy, latency = row[key]
            cells += [f"{energy:g}", f"{latency:g}"]
        lines.append(f"| {agvs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def energy_report(
    ann: nn.Module,
    snn: nn.Module,
    states: torch.Tensor,
    *,
    num_timesteps: int | None = None,
    label: str = "",
    batch_size: int = 256,
    latency_batch_sizes: Sequence[int] = (1, 256),
    latency_budget_s: float = 0.5,
) -> EnergyReport:
    """Count operations per decision on ``states`` and measure ANN / SNN latency.

    Args:
        ann: the ANN Q-network (e.g. ``PaperQNet``), taking ``[B, C, H, W]``.
        snn: its spiking version (``SpikingQNet``, ``sinabs.Network`` or sinabs ``nn.Sequential``).
        states: ``[N, C, H, W]`` states, ideally from the policy's own trajectories.
        num_timesteps: T; read from ``snn`` when omitted.
        label: shown in the report title (e.g. ``"1 AGV, k=7"``).
        batch_size: decisions per SNN forward pass while counting.
        latency_batch_sizes: batch sizes to time (``()`` skips the latency measurement).
        latency_budget_s: minimum timing duration per model and batch size.

    Returns:
        An :class:`EnergyReport`.

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(5, 5, bias=False)
        >>> snn = sinabs.from_model(ann.net, num_timesteps=4).spiking_model
        >>> states = (torch.rand(8, 5, 16, 16) < 0.05).float()
        >>> report = energy_report(ann, snn, states, latency_batch_sizes=())
        >>> report.ann_macs
        8645120
    """
    seq = as_sinabs_sequential(snn)
    steps = infer_num_timesteps(snn, num_timesteps)
    if states.dim() != 4:
        raise ValueError(f"states must be [N, C, H, W], got shape {tuple(states.shape)}")
    device = next((p.device for p in seq.parameters()), torch.device("cpu"))
    states = states.to(device=device, dtype=torch.get_default_dtype())
    input_shape = tuple(states.shape[1:])
    macs = count_macs(ann, input_shape)
    synops, spikes = _snn_counts(seq, states, steps, batch_size)
    report = EnergyReport(
        label=label,
        num_states=len(states),
        num_timesteps=steps,
        spike_fn=_spike_fn_name(seq),
        ann_macs=int(sum(macs.values())),
        ann_macs_per_layer=macs,
        snn_synops=float(sum(synops.values())),
        snn_synops_per_layer=synops,
        snn_spikes=float(sum(spikes.values())),
        snn_spikes_per_layer=spikes,
        input_events=float(states.sum()) * steps / len(states),
        latency_device=str(device),
        latency_threads=torch.get_num_threads(),
    )
    if latency_batch_sizes:
        ann_latency, snn_latency = {}, {}
        for size in latency_batch_sizes:
            reps = -(-size // len(states))
            batch = states.repeat(reps, 1, 1, 1)[:size]
            ann_latency[int(size)] = _time_per_decision(ann, batch, latency_budget_s)
            snn_latency[int(size)] = _time_per_decision(
                lambda x: spiking_q_values(seq, x, num_timesteps=steps, batch_size=len(x)),
                batch,
                latency_budget_s,
            )
        report.latency_ms = {"ann": ann_latency, "snn": snn_latency}
    sinabs.reset_states(seq)
    return report


def energy_table(reports: Sequence[EnergyReport]) -> str:
    """One markdown row per report (e.g. the 1, 2, 4, 8 AGV policies); estimates labelled."""
    lines = [
        "| policy | ANN MACs | SNN synops | SNN spikes | ANN 45 nm est. (uJ) | SNN 45 nm est. (uJ) "
        "| SNN Loihi est. (uJ) | ANN latency, CPU batch 1 (ms) | SNN latency, CPU batch 1 (ms) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in reports:
        est = {row["model"]: row["estimated_uJ"] for row in r.estimates()}
        ann_ms = r.latency_ms.get("ann", {}).get(1)
        snn_ms = r.latency_ms.get("snn", {}).get(1)
        lines.append(
            f"| {r.label or '-'} | {r.ann_macs / 1e6:.2f} M | {r.snn_synops / 1e6:.2f} M | "
            f"{r.snn_spikes:,.0f} | {_uj(est['ANN'])} | {_uj(est['SNN'])} | {_uj(est['SNN on Loihi'])} "
            f"| {'-' if ann_ms is None else f'{ann_ms:.3g}'} | {'-' if snn_ms is None else f'{snn_ms:.3g}'} |"
        )
    lines.append("")
    lines.append(
        "Energies: ESTIMATES from operation counts (45 nm: Horowitz ISSCC 2014; Loihi: 23.6 "
        "pJ/synop, Davies et al. 2018). No per-synop energy is published for Speck, so there is no "
        "Speck estimate; the paper's Speck figures are measurements (power x latency, Table III). "
        "Latency: measured on this machine's CPU."
    )
    return "\n".join(lines)
