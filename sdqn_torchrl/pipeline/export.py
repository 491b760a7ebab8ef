"""The export stage: Speck compatibility, 8-bit discretisation, NIR and energy (``export/``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from sdqn_torchrl._io import atomic_write_json, atomic_write_text
from sdqn_torchrl.pipeline.convert import load_snn
from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path
from sdqn_torchrl.training.stages import load_dataset_split

__all__ = ["stage_export"]


def stage_export(cfg: Any, run_dir: Path) -> dict:
    """Speck compatibility, 8-bit discretisation CR, NIR round trip and energy estimates."""
    from sdqn_torchrl import export
    from sdqn_torchrl.snn import conversion_rate, spiking_q_values, tied_fraction

    if cfg.export.deploy:  # fail before the report work, not after it
        export.require_real_samna()
    out = run_dir / "export"
    out.mkdir(exist_ok=True)
    teacher = load_qnet(cfg, trained_ann_path(cfg, run_dir))
    snn = load_snn(cfg, run_dir)
    _, heldout = load_dataset_split(cfg, run_dir)
    n_states = int(cfg.convert.sweep_states)
    states = heldout["observation"][: n_states if n_states > 0 else len(heldout)].float()
    input_shape = tuple(states.shape[1:])
    report = export.speck_report(snn, input_shape=input_shape)
    atomic_write_text(out / "speck_report.md", report.to_markdown())
    result: dict[str, Any] = {"speck_verdict": report.verdict, "speck_mapping": report.mapping}
    chip_net = export.discretize_for_speck(snn, input_shape=input_shape)
    with torch.no_grad():
        q_teacher = teacher(states)
        q_float = spiking_q_values(snn, states)
        q_chip = spiking_q_values(chip_net, states)
    result["cr_float"] = conversion_rate(q_teacher, q_float)
    result["cr_discretized"] = conversion_rate(q_teacher, q_chip)
    result["tied_fraction_discretized"] = tied_fraction(q_chip)
    if cfg.export.nir:
        nir_report = export.export_nir(snn, out / "policy.nir", input_shape=input_shape)
        result["nir_exact"] = bool(nir_report.exact)
        result["nir_file"] = str(out / "policy.nir")
    energy = export.energy_report(
        teacher, snn, states[: cfg.export.energy_states], label=f"{cfg.env.num_agvs} AGV"
    )
    atomic_write_text(
        out / "energy.md", energy.to_markdown()
    )  # includes the paper's Table III apart
    result["energy"] = energy.to_dict() if hasattr(energy, "to_dict") else str(energy)
    status = export.samna_status()
    result["samna"] = status.message()
    if cfg.export.deploy:
        export.make_speck_config(
            snn,
            cfg.export.speck_device,
            input_shape=input_shape,
            out_dir=out / "speck",
            deploy=True,
        )
    atomic_write_json(out / "export.json", result, default=str)
    return result
