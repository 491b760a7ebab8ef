"""The convert stage: the SNN of ``cfg.convert`` and its conversion-rate sweeps (``snn.json``,
``conversion.md``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from torch import nn

from sdqn_torchrl._io import atomic_savefig, atomic_write_csv, atomic_write_json, atomic_write_text
from sdqn_torchrl.pipeline._common import load_qnet_student, output_suffix
from sdqn_torchrl.snn import SpikingQNet, conversion_stats
from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path
from sdqn_torchrl.training.stages import load_dataset_split

__all__ = ["build_snn", "load_snn", "stage_convert"]


def build_snn(cfg: Any, ann: nn.Module, **overrides) -> SpikingQNet:
    """The SNN of ``cfg.convert`` (``overrides`` replace its fields)."""
    opts = {
        "timesteps": cfg.convert.timesteps,
        "first_layer_scale": cfg.convert.first_layer_scale,
        "spike_mode": cfg.convert.spike_mode,
        "readout": cfg.convert.readout,
    }
    opts.update(overrides)
    biased = any(
        getattr(m, "bias", None) is not None and bool(m.bias.detach().any())
        for m in ann.modules()
        if isinstance(m, (nn.Conv2d, nn.Linear))
    )
    return SpikingQNet.from_ann(ann, drop_bias=biased, **opts)


def stage_convert(cfg: Any, run_dir: Path) -> dict:
    """Convert the student (and, for comparison, the raw teacher) and measure conversion rates.

    Writes ``snn.json`` (the deployed SNN's settings), ``conversion.csv`` and ``conversion.md``:
    CR at the configured T for every k of ``sweep_scales`` with and without distillation and
    for every spike mode (Table II), and CR against T for the raw and distilled networks, each
    CR next to the fraction of tied / silent SNN outputs (ties count as misses). States: the
    held-out side of the dataset's by-episode split (``convert.sweep_states`` of them; 0 = all).
    The raw teacher has biases: its conversion drops them (what conversion without
    distillation costs). ``convert.output_suffix`` names the files ``conversion<suffix>.md``,
    ``snn<suffix>.json``, ... (``snn.json``, the deployed SNN, only without a suffix).
    """
    teacher_path = trained_ann_path(cfg, run_dir)
    teacher = load_qnet(cfg, teacher_path)
    student = load_qnet_student(cfg, run_dir)
    _, heldout = load_dataset_split(cfg, run_dir)
    n_states = int(cfg.convert.sweep_states)
    states = heldout["observation"][: n_states if n_states > 0 else len(heldout)].float()
    suffix = output_suffix(getattr(cfg.convert, "output_suffix", ""))
    rows = []
    nets = {"raw": teacher, "distilled": student} if student is not None else {"raw": teacher}
    for label, ann in nets.items():
        for mode in cfg.convert.sweep_spike_modes:
            for k in cfg.convert.sweep_scales:
                snn = build_snn(cfg, ann, first_layer_scale=float(k), spike_mode=mode)
                stats = conversion_stats(teacher, snn, states)
                rows.append(
                    {
                        "sweep": "scale",
                        "network": label,
                        "spike_mode": mode,
                        "k": float(k),
                        "timesteps": cfg.convert.timesteps,
                        "cr": stats["cr"],
                        "tied_fraction": stats["tied_fraction"],
                        "silent_fraction": stats["silent_fraction"],
                        "states": stats["states"],
                    }
                )
        t_states = states[: cfg.convert.sweep_timesteps_states]
        for t in cfg.convert.sweep_timesteps:
            snn = build_snn(cfg, ann, timesteps=int(t))
            stats = conversion_stats(teacher, snn, t_states)
            rows.append(
                {
                    "sweep": "timesteps",
                    "network": label,
                    "spike_mode": cfg.convert.spike_mode,
                    "k": cfg.convert.first_layer_scale,
                    "timesteps": int(t),
                    "cr": stats["cr"],
                    "tied_fraction": stats["tied_fraction"],
                    "silent_fraction": stats["silent_fraction"],
                    "states": stats["states"],
                }
            )
    deployed = student if student is not None else teacher
    snn = build_snn(cfg, deployed)
    stats = conversion_stats(teacher, snn, states)
    settings = {
        "source": "student.pt" if student is not None else teacher_path.name,
        "teacher": teacher_path.name,  # the reference of every CR above
        "timesteps": cfg.convert.timesteps,
        "first_layer_scale": cfg.convert.first_layer_scale,
        "spike_mode": cfg.convert.spike_mode,
        "readout": cfg.convert.readout,
        "conversion_rate": stats["cr"],
        "tied_fraction": stats["tied_fraction"],
        "silent_fraction": stats["silent_fraction"],
        "states": len(states),
        "states_from": "held-out episodes of the by-episode split (dataset.json)",
    }
    if rows:
        atomic_write_csv(run_dir / f"conversion{suffix}.csv", rows, fieldnames=list(rows[0]))
        atomic_write_text(
            run_dir / f"conversion{suffix}.md", _conversion_markdown(rows, cfg, len(states))
        )
        if any(r["sweep"] == "timesteps" for r in rows):
            _plot_cr(rows, run_dir / f"cr_vs_timesteps{suffix}.png")
    atomic_write_json(run_dir / f"snn{suffix}.json", settings)  # last: marks the stage complete
    return settings


def load_snn(cfg: Any, run_dir: Path) -> SpikingQNet:
    """The SNN described by ``run_dir/snn.json``."""
    path = run_dir / "snn.json"
    if not path.exists():
        raise FileNotFoundError(f"{str(path)!r} does not exist: run the convert stage first")
    settings = json.loads(path.read_text())
    ann = load_qnet(cfg, run_dir / settings["source"])
    return build_snn(
        cfg,
        ann,
        timesteps=settings["timesteps"],
        first_layer_scale=settings["first_layer_scale"],
        spike_mode=settings["spike_mode"],
        readout=settings["readout"],
    )


def _conversion_markdown(rows: list[dict], cfg: Any, n_states: int | None = None) -> str:
    def cell(r: dict) -> str:
        return f"{100 * r['cr']:.2f} ({100 * r['tied_fraction']:.1f})"

    scales = sorted({r["k"] for r in rows if r["sweep"] == "scale"})
    times = sorted({r["timesteps"] for r in rows if r["sweep"] == "timesteps"})
    lines = [
        f"# Conversion rate (CR, %) at T={cfg.convert.timesteps}"
        + (f", {n_states} held-out states" if n_states else ""),
        "",
        "In parentheses: % of states whose SNN output is tied at the top (all-zero outputs "
        "included); a tie counts as a miss.",
        "",
    ]
    if scales:
        lines += [
            "| network | spike mode | " + " | ".join(f"k={k:g}" for k in scales) + " |",
            "|---|---|" + "---|" * len(scales),
        ]
    for net in ("raw", "distilled"):
        for mode in cfg.convert.sweep_spike_modes:
            cells = [
                r
                for r in rows
                if r["sweep"] == "scale" and r["network"] == net and r["spike_mode"] == mode
            ]
            if cells:
                lines.append(f"| {net} | {mode} | " + " | ".join(cell(r) for r in cells) + " |")
    silent = [r for r in rows if r["sweep"] == "scale"]
    if silent:
        lines += ["", "Silent outputs (all zero, % of states):", ""]
        lines += ["| network | spike mode | " + " | ".join(f"k={k:g}" for k in scales) + " |"]
        lines += ["|---|---|" + "---|" * len(scales)]
        for net in ("raw", "distilled"):
            for mode in cfg.convert.sweep_spike_modes:
                cells = [r for r in silent if r["network"] == net and r["spike_mode"] == mode]
                if cells:
                    lines.append(
                        f"| {net} | {mode} | "
                        + " | ".join(f"{100 * r['silent_fraction']:.1f}" for r in cells)
                        + " |"
                    )
    if times:
        t_states = next(r["states"] for r in rows if r["sweep"] == "timesteps")
        lines += [
            "",
            f"# CR (%) against time steps T (k={cfg.convert.first_layer_scale:g}, "
            f"{cfg.convert.spike_mode}-spike, {t_states} states; tied % in parentheses)",
            "",
            "| network | " + " | ".join(f"T={t}" for t in times) + " |",
            "|---|" + "---|" * len(times),
        ]
        for net in ("raw", "distilled"):
            cells = [r for r in rows if r["sweep"] == "timesteps" and r["network"] == net]
            if cells:
                lines.append(f"| {net} | " + " | ".join(cell(r) for r in cells) + " |")
    return "\n".join(lines) + "\n"


def _plot_cr(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for net in ("raw", "distilled"):
        cells = [r for r in rows if r["sweep"] == "timesteps" and r["network"] == net]
        if cells:
            ax.plot(
                [r["timesteps"] for r in cells], [r["cr"] for r in cells], marker="o", label=net
            )
    ax.set_xscale("log", base=2)
    ax.set_xlabel("time steps T")
    ax.set_ylabel("conversion rate")
    ax.set_ylim(0, 1.02)
    ax.legend()
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
