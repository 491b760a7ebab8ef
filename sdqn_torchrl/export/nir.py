"""NIR export of the spiking Q-network, with a write / read / rebuild round-trip check.

NIR (the Neuromorphic Intermediate Representation) lets the converted policy move to other
neuromorphic stacks (Loihi via Lava, SpiNNaker2, Xylo via Rockpool). ``sinabs.to_nir`` has no
average pooling, so AvgPool2d becomes ``sl.SumPool2d`` with the next layer's weights scaled by 1/k^2
(:func:`~sdqn_torchrl.snn.avgpool_to_sumpool`); ``nir.write`` needs every convolution's
input shape, which is recorded from a forward pass before ``graph.infer_types()``.
"""

from __future__ import annotations

import contextlib
import io
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import nir
import numpy as np
import sinabs
import sinabs.layers as sl
import torch
from torch import nn

from sdqn_torchrl.snn import (
    as_sinabs_sequential,
    avgpool_to_sumpool,
    infer_input_shape,
    infer_num_timesteps,
    run_frames,
)

__all__ = ["NIRExportReport", "check_nir_roundtrip", "export_nir", "load_nir", "to_nir_graph"]


@dataclass
class NIRExportReport:
    """What was written and whether it reads back to the same network.

    Attributes:
        path: the ``.nir`` file.
        node_types: NIR node type -> count.
        num_test_inputs: random binary states used by the check (each over T steps).
        max_abs_diff_roundtrip: rebuilt (``sinabs.from_nir``) vs exported network, all T frames.
        max_abs_diff_vs_source: exported (SumPool) network vs the network passed in (AvgPool).
        action_agreement: CR between the rebuilt network and the network passed in.
        exact: the rebuilt network's outputs equal the exported network's, bit for bit.
        exact_vs_source: ... and equal the outputs of the network passed in (AvgPool form).
    """

    path: str
    input_shape: tuple[int, int, int]
    num_timesteps: int
    node_types: dict[str, int]
    num_test_inputs: int
    max_abs_diff_roundtrip: float
    max_abs_diff_vs_source: float
    action_agreement: float
    exact: bool
    exact_vs_source: bool
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["input_shape"] = list(self.input_shape)
        return out

    def to_markdown(self) -> str:
        types = ", ".join(f"{k} x{v}" for k, v in sorted(self.node_types.items()))
        lines = [
            f"### NIR export: {'exact round trip' if self.exact else '**round trip NOT exact**'}",
            "",
            "| item | value |",
            "|---|---|",
            f"| file | `{self.path}` |",
            f"| input | {'x'.join(map(str, self.input_shape))}, T = {self.num_timesteps} |",
            f"| nodes | {types} |",
            f"| test inputs | {self.num_test_inputs} random binary states |",
            f"| max abs diff, read back vs written | {self.max_abs_diff_roundtrip:g} |",
            f"| max abs diff, written (SumPool) vs source (AvgPool) | {self.max_abs_diff_vs_source:g} |",
            f"| action agreement, read back vs source | {self.action_agreement:.4f} |",
        ]
        lines += [f"\n- {note}" for note in self.notes]
        return "\n".join(lines)


def _nir_ready(snn: nn.Module) -> nn.Sequential:
    return avgpool_to_sumpool(as_sinabs_sequential(snn))


def to_nir_graph(
    snn: nn.Module,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    model_name: str = "sdqn",
) -> tuple[nir.NIRGraph, nn.Sequential]:
    """``sinabs.to_nir`` of the SumPool form of ``snn``, with conv input shapes and types set.

    Returns:
        ``(graph, exported sequential)``; the sequential is what the graph describes.

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> graph, _ = to_nir_graph(seq, (5, 16, 16))
        >>> sorted({type(n).__name__ for n in graph.nodes.values()})
        ['Conv2d', 'Flatten', 'IF', 'Input', 'Output', 'SumPool2d']
    """
    shape = infer_input_shape(snn, input_shape)
    steps = infer_num_timesteps(snn, num_timesteps)
    seq = _nir_ready(snn)
    device = next((p.device for p in seq.parameters()), torch.device("cpu"))
    sample = torch.zeros((steps, *shape), device=device)
    input_shapes: dict[str, tuple[int, ...]] = {}
    hooks = [
        module.register_forward_hook(
            lambda mod, args, out, name=name: input_shapes.__setitem__(
                name, tuple(args[0].shape[1:])
            )
        )
        for name, module in seq.named_children()
    ]
    try:
        sinabs.reset_states(seq)
        with torch.no_grad():
            seq(sample)  # initialises the IAF states, whose shapes to_nir reads
        graph = sinabs.to_nir(seq, sample, model_name=model_name)
    finally:
        for hook in hooks:
            hook.remove()
    for name, node in graph.nodes.items():
        if isinstance(node, (nir.Conv2d, nir.Conv1d)) and name in input_shapes:
            node.input_shape = np.asarray(input_shapes[name][1:])  # spatial dims only
    with contextlib.redirect_stdout(io.StringIO()):  # nir prints progress in infer_types
        graph.infer_types()
    sinabs.reset_states(seq)
    return graph, seq


def load_nir(path: str | Path, num_timesteps: int) -> nn.Module:
    """Read a ``.nir`` file and rebuild it as a sinabs network (``sinabs.from_nir``).

    The result is nirtorch's ``GraphExecutor``; its forward returns ``(output, state)`` and takes
    ``(B*T, C, H, W)`` like the exported network.
    """
    return sinabs.from_nir(nir.read(str(path)), num_timesteps=num_timesteps)


def check_nir_roundtrip(
    snn: nn.Module,
    path: str | Path,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    states: torch.Tensor | None = None,
    num_test_inputs: int = 32,
    density: float = 0.1,
    seed: int = 0,
) -> NIRExportReport:
    """Read ``path`` back, rebuild it and compare its outputs with ``snn`` on binary states.

    Args:
        snn: the network that was exported.
        path: the ``.nir`` file.
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        states: test states ``[N, C, H, W]``; random binary ones (``density`` ones) when omitted.
        num_test_inputs: number of random states.
        density: fraction of ones in the random states.
        seed: random seed for the states.

    Returns:
        A :class:`NIRExportReport`.
    """
    shape = infer_input_shape(snn, input_shape)
    source = as_sinabs_sequential(snn)
    steps = infer_num_timesteps(snn, num_timesteps)
    exported = _nir_ready(snn)  # deterministic: the same network export_nir wrote
    rebuilt = load_nir(path, steps)
    device = next((p.device for p in source.parameters()), torch.device("cpu"))
    rebuilt.to(device)
    if states is None:
        generator = torch.Generator().manual_seed(seed)
        states = (torch.rand((num_test_inputs, *shape), generator=generator) < density).float()
    states = states.reshape(-1, *shape).to(device=device, dtype=torch.get_default_dtype())
    frames = states.repeat_interleave(steps, dim=0)
    with torch.no_grad():
        out_source = run_frames(source, frames)
        out_exported = run_frames(exported, frames)
        out_rebuilt = run_frames(rebuilt, frames)
    q_source = out_source.reshape(len(states), steps, -1).sum(1)
    q_rebuilt = out_rebuilt.reshape(len(states), steps, -1).sum(1)
    notes = []
    if any(
        isinstance(m, (nn.Conv2d, nn.Linear)) and m.bias is not None and bool((m.bias != 0).any())
        for m in exported
    ):
        notes.append("The network has biases: NIR keeps them, but Speck deployment wants none.")
    if any(isinstance(m, sl.IAF) and m.min_v_mem is None for m in exported):
        notes.append(
            "NIR's IF node has no lower membrane bound; sinabs.from_nir sets min_v_mem = -threshold."
        )
    graph = nir.read(str(path))
    return NIRExportReport(
        path=str(path),
        input_shape=shape,
        num_timesteps=steps,
        node_types=dict(Counter(type(n).__name__ for n in graph.nodes.values())),
        num_test_inputs=len(states),
        max_abs_diff_roundtrip=float((out_rebuilt - out_exported).abs().max()),
        max_abs_diff_vs_source=float((out_exported - out_source).abs().max()),
        action_agreement=float((q_rebuilt.argmax(-1) == q_source.argmax(-1)).float().mean()),
        exact=bool(torch.equal(out_rebuilt, out_exported)),
        exact_vs_source=bool(torch.equal(out_rebuilt, out_source)),
        notes=notes,
    )


def export_nir(
    snn: nn.Module,
    path: str | Path,
    input_shape: Sequence[int] | None = None,
    *,
    num_timesteps: int | None = None,
    check: bool = True,
    states: torch.Tensor | None = None,
    num_test_inputs: int = 32,
    seed: int = 0,
) -> NIRExportReport | None:
    """Write ``snn`` (bias-free sinabs SNN) to a ``.nir`` file and check the round trip.

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or sinabs ``nn.Sequential``.
        path: output file (parent directories are created).
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        check: read the file back and compare outputs (see :func:`check_nir_roundtrip`).
        states: test states for the check; random binary ones when omitted.
        num_test_inputs: number of random test states.
        seed: random seed for the test states.

    Returns:
        The :class:`NIRExportReport`, or ``None`` with ``check=False``.

    Examples:
        >>> import sinabs, tempfile, os
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     report = export_nir(seq, os.path.join(tmp, "policy.nir"), (5, 16, 16), num_test_inputs=4)
        >>> report.exact
        True
    """
    graph, _ = to_nir_graph(snn, input_shape, num_timesteps=num_timesteps)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    nir.write(str(path), graph)
    if not check:
        return None
    return check_nir_roundtrip(
        snn,
        path,
        input_shape,
        num_timesteps=num_timesteps,
        states=states,
        num_test_inputs=num_test_inputs,
        seed=seed,
    )
