"""The pipeline after training: collect -> distill -> convert -> evaluate -> export.

Each stage is a function that reads the artefacts of the previous ones from a run directory and
writes its own next to them, so the Hydra apps (``sdqn-distill``, ``sdqn-convert``,
``sdqn-eval``, ``sdqn-export``, ``sdqn-pipeline``) are thin wrappers and every stage can be rerun
alone. Artefacts::

    run_dir/policy_best.pt, policy.pt trained ANN (train stage): selected on the validation jobs,
                                      and the last weights; ``source_checkpoint`` chooses
    run_dir/trajectories/             visited states + teacher Q-values (collect)
    run_dir/student.pt, distill.json  bias-free distilled student (distill)
    run_dir/snn.json, conversion.md   SNN settings and conversion-rate tables (convert)
    run_dir/evaluation.json           ANN / SNN job metrics (evaluate)
    run_dir/export/                   Speck report, NIR file, energy report (export)
    run_dir/pipeline_summary.md       the summary table
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from sdqn_torchrl._io import (
    atomic_savefig,
    atomic_torch_save,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
)
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, conversion_stats, to_spiking_policy
from sdqn_torchrl.training.checkpointing import CheckpointMismatchError, trained_policy_file
from sdqn_torchrl.training.collect import (
    collect_trajectories,
    dataset_settings,
    extra_training_states,
    load_split,
)
from sdqn_torchrl.training.dqn import build_qnet, make_qvalue_actor, seed_everything
from sdqn_torchrl.training.env_factory import make_eval_env, observation_channels

__all__ = [
    "load_qnet",
    "trained_ann_path",
    "load_dataset_split",
    "file_sha256",
    "read_lineage",
    "describe_lineage",
    "stage_collect",
    "stage_distill",
    "stage_convert",
    "stage_evaluate",
    "stage_evaluate_shields",
    "stage_export",
    "build_snn",
    "summary_table",
]


def load_qnet(cfg: Any, path: str | Path) -> nn.Module:
    """Rebuild a Q-network from a ``policy.pt``/``student.pt`` (checks its architecture)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{str(path)!r} does not exist: run the stage that writes it first (train writes "
            f"policy.pt, distill writes student.pt), or point source= at a run directory"
        )
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or "state_dict" not in payload:
        raise CheckpointMismatchError(f"{str(path)!r} is not a policy file written by sdqn-torchrl")
    arch = payload.get("architecture", {})
    grid = _grid_for(cfg, path, tuple(arch.get("grid_shape", (16, 16))))
    if arch.get("class") == "PaperQNet":
        net = PaperQNet(arch["in_channels"], arch["num_actions"], grid, bias=arch["bias"])
    else:
        net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, grid)
    expected = {"in_channels": observation_channels(cfg), "num_actions": cfg.env.num_actions}
    diffs = [
        f"{k}: file {arch.get(k)!r} vs config {v!r}"
        for k, v in expected.items()
        if arch.get(k) != v
    ]
    if diffs:
        raise CheckpointMismatchError(
            f"{str(path)!r} does not match this configuration ({'; '.join(diffs)}); use the "
            f"experiment it was trained with"
        )
    net.load_state_dict(payload["state_dict"])
    return net.to(cfg.device).eval()


def trained_ann_path(cfg: Any, run_dir: str | Path) -> Path:
    """The trained ANN every stage reads from ``run_dir``, as ``cfg.source_checkpoint`` says.

    ``auto`` (default): ``policy_best.pt`` (the weights selected on the validation jobs) when
    the run has it, else ``policy.pt``; ``best`` / ``last``: exactly ``policy_best.pt`` /
    ``policy.pt``, a clear error when the file is missing (see
    :func:`~sdqn_torchrl.training.checkpointing.trained_policy_file`).
    """
    return trained_policy_file(run_dir, getattr(cfg, "source_checkpoint", "auto"))


def _checkpoint_record(path: Path) -> dict:
    """Which trained ANN a reported number came from: file name and SHA-256."""
    return {"checkpoint": path.name, "checkpoint_sha256": file_sha256(path)}


def _grid_for(cfg: Any, path: Path, file_grid: tuple[int, ...]) -> tuple[int, int]:
    """The grid to build a saved network on: its own, or with ``model.grid_transfer`` the
    layout's (the paper network's weights do not depend on the grid: its last pooling averages
    over ``(H/4, W/4)``, and its two last layers are 1x1 convolutions)."""
    from sdqn_torchrl.envs.layout import WarehouseLayout

    grid = tuple(int(v) for v in WarehouseLayout.load(cfg.env.layout).shape)
    file_grid = tuple(int(v) for v in file_grid)
    if file_grid == grid:
        return grid
    if not getattr(cfg.model, "grid_transfer", False):
        raise CheckpointMismatchError(
            f"{str(path)!r} was trained on a {file_grid[0]}x{file_grid[1]} grid, but the layout "
            f"{cfg.env.layout!r} is {grid[0]}x{grid[1]}. Use the layout it was trained on, or "
            "pass model.grid_transfer=true to run the same weights on this grid (a transfer: "
            "its last pooling then averages over a larger map it never saw)"
        )
    return grid


def load_dataset_split(cfg: Any, run_dir: Path) -> tuple[TensorDictBase, TensorDictBase]:
    """``(train, heldout)`` of ``run_dir/trajectories``: the by-episode split recorded in its
    ``dataset.json`` at collection. The dataset must match ``cfg`` (collection settings and
    ``collect.heldout_fraction`` / ``split_seed`` / ``dedup``); otherwise this fails naming the
    difference."""
    return load_split(
        Path(run_dir) / "trajectories",
        expect=dataset_settings(cfg),
        heldout_fraction=cfg.collect.heldout_fraction,
        split_seed=cfg.collect.split_seed,
        dedup=cfg.collect.dedup,
    )


def stage_collect(cfg: Any, run_dir: Path) -> dict:
    """Roll out the trained ANN and store its visited states (``run_dir/trajectories``)."""
    teacher = load_qnet(cfg, trained_ann_path(cfg, run_dir))
    actor = make_qvalue_actor(teacher, cfg.env.num_actions)
    data = collect_trajectories(
        cfg,
        actor,
        cfg.collect.num_states,
        run_dir / "trajectories",
        seed=cfg.collect.seed,
        epsilon=cfg.collect.epsilon,
    )
    return {"states": len(data), "ones_fraction": float(data["observation"].float().mean())}


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file (the lineage's parent identity)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_lineage(path: str | Path) -> dict | None:
    """The ``lineage`` recorded in a ``student.pt`` (``None`` for files written before it)."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    return payload.get("lineage") if isinstance(payload, dict) else None


def _dataset_record(run_dir: Path) -> dict:
    meta = run_dir / "trajectories" / "dataset.json"
    record = json.loads(meta.read_text()) if meta.exists() else {}
    split = record.get("split", {})
    return {
        "num_states": record.get("num_states"),
        "collect_seed": record.get("seed"),
        "epsilon": record.get("epsilon"),
        "job_stream": record.get("job_stream"),
        "split": {k: v for k, v in split.items() if k != "heldout_episodes"},
        "heldout_episodes": split.get("heldout_episodes"),
        "dataset_json_sha256": file_sha256(meta) if meta.exists() else None,
    }


def stage_distill(cfg: Any, run_dir: Path) -> dict:
    """Hard-label distillation of the teacher into a bias-free student (``student.pt``).

    Trains on the training side of the by-episode split only. Records its own lineage in
    ``student.pt`` (``"lineage"``) and ``distill.json``: the stages that ran (distillation
    epochs, SNN-aware fine-tuning epochs and whether keep-best accepted them), the parent file
    it started from with its SHA-256 (and the parent's own lineage, when recorded), the teacher
    and the dataset (collection settings, split).
    """
    from sdqn_torchrl.training.distill import distill

    teacher_path = trained_ann_path(cfg, run_dir)
    teacher = load_qnet(cfg, teacher_path)
    train, heldout = load_dataset_split(cfg, run_dir)
    extra_paths = list(getattr(cfg.distill, "extra_trajectories", None) or [])
    extra = []
    if extra_paths:
        train, extra = extra_training_states(cfg, extra_paths, train, teacher)
    student = None
    student_path = run_dir / "student.pt"
    if cfg.distill.init_from == "student":
        student = load_qnet(cfg, student_path).train()
        parent = {
            "kind": "student",
            "file": str(student_path),
            "sha256": file_sha256(student_path),
            "lineage": read_lineage(student_path),  # None: a student from before lineages
        }
    elif cfg.distill.init_from == "teacher":
        parent = {
            "kind": "teacher",
            "file": str(teacher_path),
            "sha256": file_sha256(teacher_path),
        }
    else:
        raise ValueError(
            f"distill.init_from must be 'teacher' or 'student', got {cfg.distill.init_from!r}"
        )
    holdout_by = getattr(cfg.distill, "holdout_by", "state")
    if holdout_by not in ("state", "episode"):
        raise ValueError(f"distill.holdout_by must be 'state' or 'episode', got {holdout_by!r}")

    def groups(data: TensorDictBase) -> torch.Tensor | None:
        return data["episode"] if holdout_by == "episode" else None

    stages: list[dict] = []
    if cfg.distill.epochs > 0:
        from sdqn_torchrl.training.precision import resolve_precision

        precision = resolve_precision(getattr(cfg.distill, "precision", "fp32"), cfg.device)
        student, report = distill(
            teacher,
            train["observation"],
            student=student,
            teacher_q=train["q_values"],
            holdout_fraction=0.1,
            holdout_groups=groups(train),
            epochs=cfg.distill.epochs,
            lr=cfg.distill.lr,
            lr_schedule=cfg.distill.lr_schedule,
            batch_size=cfg.distill.batch_size,
            seed=cfg.seed,
            device=cfg.device,
            precision=precision,
            quantize=_distill_quantize(cfg),
            progress=cfg.progress,
        )
        stages.append(
            {
                "stage": "distill",
                "labels": "hard (teacher argmax), cross-entropy",
                "epochs": int(cfg.distill.epochs),
                "lr": float(cfg.distill.lr),
                "lr_schedule": cfg.distill.lr_schedule,
                "batch_size": int(cfg.distill.batch_size),
                "precision": precision,
                "quantized": _distill_quantize(cfg),
                "holdout_by": holdout_by,
                "kept_epoch": int(report["best_epoch"]),
                "changed_weights": bool(report["best_epoch"] > 0),
            }
        )
    elif student is None:
        raise ValueError(
            "distill.epochs=0 skips distillation, which needs a student to start from: pass "
            "distill.init_from=student (the run's student.pt) or distill.epochs >= 1"
        )
    else:
        report = {"skipped": "distill.epochs=0: continued from the run's student.pt"}
    if cfg.distill.snn_epochs > 0:
        from sdqn_torchrl.snn import spiking_finetune

        snn_train = _subset(train, int(getattr(cfg.distill, "snn_states", 0)), cfg.seed)
        student, report["snn_finetune"] = spiking_finetune(
            student.train(),
            snn_train["observation"],
            snn_train["q_values"].reshape(-1, snn_train["q_values"].shape[-1]).argmax(-1),
            timesteps=cfg.convert.timesteps,
            first_layer_scale=cfg.convert.first_layer_scale,
            spike_mode=cfg.convert.spike_mode,
            readout=cfg.convert.readout,
            epochs=cfg.distill.snn_epochs,
            lr=cfg.distill.snn_lr,
            batch_size=cfg.distill.snn_batch_size,
            holdout_fraction=0.1,
            holdout_groups=groups(snn_train),
            seed=cfg.seed,
            device=cfg.device,
            progress=cfg.progress,
        )
        kept = int(report["snn_finetune"]["best_epoch"])
        stages.append(
            {
                "stage": "snn_finetune",
                "epochs": int(cfg.distill.snn_epochs),
                "lr": float(cfg.distill.snn_lr),
                "timesteps": int(cfg.convert.timesteps),
                "first_layer_scale": float(cfg.convert.first_layer_scale),
                "spike_mode": cfg.convert.spike_mode,
                "states": len(snn_train),
                "holdout_by": holdout_by,
                "kept_epoch": kept,
                # keep-best returns epoch 0 (its input) when no epoch improved: rejected
                "accepted": kept > 0,
            }
        )
    lineage = {
        "stages": stages,
        "init_from": parent,
        "teacher": {"file": str(teacher_path), "sha256": file_sha256(teacher_path)},
        "dataset": _dataset_record(run_dir),
        "extra_trajectories": extra,
        "trained_on": {"train_states": len(train), "heldout_states_unused": len(heldout)},
        "summary": describe_lineage({"stages": stages, "init_from": parent}),
    }
    report["lineage"] = lineage
    atomic_torch_save(
        {
            "state_dict": student.state_dict(),
            "architecture": student.architecture(),
            "lineage": lineage,
        },
        student_path,
    )
    atomic_write_json(run_dir / "distill.json", report, default=float)
    return report


def _distill_quantize(cfg: Any) -> dict | None:
    """``distill.quantized``: the SNN settings the distillation quantises for (``cfg.convert``)."""
    if not getattr(cfg.distill, "quantized", False):
        return None
    return {
        "timesteps": int(cfg.convert.timesteps),
        "first_layer_scale": float(cfg.convert.first_layer_scale),
        "spike_mode": str(cfg.convert.spike_mode),
    }


def _subset(data: TensorDictBase, n: int, seed: int) -> TensorDictBase:
    """``n`` states of ``data`` drawn without replacement (seeded; all of them for ``n <= 0``
    or ``n >= len(data)``), in their stored order."""
    if n <= 0 or n >= len(data):
        return data
    idx = torch.randperm(len(data), generator=torch.Generator().manual_seed(int(seed)))[:n]
    return data[idx.sort().values]


def describe_lineage(lineage: dict | None, depth: int = 0) -> str:
    """One sentence per generation: what produced the student (from the recorded lineage).

    Examples:
        >>> describe_lineage({"stages": [{"stage": "distill", "epochs": 6, "kept_epoch": 6,
        ...     "changed_weights": True}], "init_from": {"kind": "teacher"}})
        'from the teacher: 6 distillation epochs (kept epoch 6)'
    """
    if lineage is None:
        return "unrecorded (a file from before lineages were recorded)"
    parts = []
    for st in lineage.get("stages", []):
        if st["stage"] == "distill":
            parts.append(f"{st['epochs']} distillation epochs (kept epoch {st['kept_epoch']})")
        elif st["stage"] == "snn_finetune":
            verdict = "accepted" if st["accepted"] else "rejected by keep-best"
            parts.append(f"{st['epochs']} SNN-aware fine-tuning epoch(s), {verdict}")
    parent = lineage.get("init_from", {})
    head = "from the teacher" if parent.get("kind") == "teacher" else "from a student"
    text = f"{head}: " + ("; ".join(parts) if parts else "no training stage")
    if parent.get("kind") == "student":
        text += f" <- [{describe_lineage(parent.get('lineage'), depth + 1)}]"
    return text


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
    suffix = _suffix(getattr(cfg.convert, "output_suffix", ""))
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


def _suffix(value: str | None) -> str:
    value = str(value or "")
    if value and not all(c.isalnum() or c in "_-." for c in value):
        raise ValueError(f"output_suffix={value!r} may hold only letters, digits, '_', '-' and '.'")
    return value


def load_qnet_student(cfg: Any, run_dir: Path) -> nn.Module | None:
    path = run_dir / "student.pt"
    return load_qnet(cfg, path) if path.exists() else None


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


def stage_evaluate(cfg: Any, run_dir: Path, which: tuple[str, ...] = ("ann", "snn")) -> dict:
    """Job metrics on the **test** jobs (``eval.test_jobs``, ``eval.test_seed``): the ANN as
    trained, the student and the SNN with the safety filter. Reported numbers only: nothing
    reads them to choose or stop anything (selection uses the validation jobs)."""
    from sdqn_torchrl.streams import eval_stream

    results = {}
    path = run_dir / f"evaluation{_suffix(getattr(cfg.eval, 'output_suffix', ''))}.json"
    if path.exists():
        results = json.loads(path.read_text())
    teacher_path = trained_ann_path(cfg, run_dir)
    teacher = load_qnet(cfg, teacher_path)
    actor = make_qvalue_actor(teacher, cfg.env.num_actions)
    seed, jobs = eval_stream(cfg, "test")
    for name in which:
        seed_everything(seed)
        if name == "ann":
            policy, safety = actor, cfg.eval.safety_filter
        elif name == "student":
            policy, safety = (
                make_qvalue_actor(load_qnet(cfg, run_dir / "student.pt"), cfg.env.num_actions),
                True,
            )
        elif name == "snn":
            policy, safety = to_spiking_policy(actor, snn=load_snn(cfg, run_dir)), True
        else:
            raise ValueError(f"policy must be 'ann', 'student' or 'snn', got {name!r}")
        env = make_eval_env(cfg, safety_filter=safety, stream="test")
        metrics = evaluate_policy(
            env,
            policy,
            seed=seed,
            progress=cfg.progress,
            max_agent_actions=cfg.eval.max_agent_actions,
        )
        results[name] = {
            "job_stream": {"stream": "test", "test_seed": int(cfg.eval.test_seed), "jobs": jobs},
            **_checkpoint_record(_policy_file(name, run_dir, teacher_path)),
            "safety_filter": safety,
            "safety_fallback": cfg.eval.safety_fallback if safety else None,
            **metrics.summary(),
            "jobs_detail": metrics.to_dict(),
        }
    atomic_write_json(path, results, default=float)
    return results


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


def summary_table(run_dir: Path) -> str:
    """Markdown summary of every stage that ran in ``run_dir``."""
    lines = ["| stage | metric | value |", "|---|---|---|"]

    def add(stage, metric, value):
        if isinstance(value, float):
            value = f"{value:.4g}"
        lines.append(f"| {stage} | {metric} | {value} |")

    ev = (
        json.loads((run_dir / "evaluation.json").read_text())
        if (run_dir / "evaluation.json").exists()
        else {}
    )
    for name in ("ann", "student", "snn"):
        if name in ev:
            r = ev[name]
            stream = r.get("job_stream", {})
            where = f"evaluate {name} ({stream.get('jobs', '?')} {stream.get('stream', '?')} jobs)"
            add(where, "completion degree", r["completion_degree"])
            add(where, "action length (finished jobs)", r["action_length"])
            add(where, "collisions / job", r["collisions"])
            add(where, "safety overrides / job", r["safety_overrides"])
    if (run_dir / "distill.json").exists():
        d = json.loads((run_dir / "distill.json").read_text())
        for key in ("initial_agreement", "final_agreement"):
            if key in d:
                add(
                    "distill",
                    f"teacher/student {key.replace('_', ' ')} ({d.get('agreement_on', '')})",
                    d[key],
                )
        if "lineage" in d:
            add("distill", "lineage", d["lineage"]["summary"])
        tuned = d.get("snn_finetune")
        if tuned:
            c = tuned["config"]
            where = f"T={c['timesteps']}, k={c['first_layer_scale']:g}, {c['spike_mode']}"
            for key in ("initial_agreement", "final_agreement"):
                add(
                    "SNN-aware fine-tuning",
                    f"teacher/SNN {key.replace('_', ' ')} ({where}, held-out)",
                    tuned[key],
                )
    if (run_dir / "snn.json").exists():
        s = json.loads((run_dir / "snn.json").read_text())
        add(
            "convert",
            f"CR (T={s['timesteps']}, k={s['first_layer_scale']:g}, {s['spike_mode']})",
            s["conversion_rate"],
        )
        if "tied_fraction" in s:
            add("convert", "SNN outputs tied at the top (counted as misses)", s["tied_fraction"])
    if (run_dir / "export" / "export.json").exists():
        e = json.loads((run_dir / "export" / "export.json").read_text())
        add("export", "Speck verdict", e["speck_verdict"])
        energy = e.get("energy", {})
        if isinstance(energy, dict) and "snn_synops" in energy:
            add("export", "ANN MACs / decision", f"{energy['ann_macs']:,.0f}")
            add("export", "SNN synops / decision", f"{energy['snn_synops']:,.0f}")
            for est in energy.get("estimates", []):
                uj = est["estimated_uJ"]
                value = f"{uj[0]:.3g}-{uj[1]:.3g}" if isinstance(uj, list) else f"{uj:.3g}"
                add("export", f"ESTIMATED uJ / decision, {est['model']} ({est['basis']})", value)
        add("export", "CR discretized (8-bit)", e["cr_discretized"])
        if "nir_exact" in e:
            add("export", "NIR round trip exact", e["nir_exact"])
    return "\n".join(lines) + "\n"


def _shield_spec(cfg: Any, name: str) -> tuple[str, int | None]:
    """``"stay" | "best_safe" | "pibt" | "pibt:K" | "pibt:none"`` -> (fallback, age fallback)."""
    if name in ("stay", "best_safe", "none"):
        return name, None
    if name == "pibt":
        return "pibt", cfg.eval.pibt_age_fallback
    if name.startswith("pibt:"):
        k = name.split(":", 1)[1]
        if k == "none" or k.isdigit():
            return "pibt", None if k == "none" else int(k)
    raise ValueError(
        f"eval.shields entries must be 'stay', 'best_safe', 'pibt', 'pibt:<K>' or 'pibt:none', "
        f"got {name!r}"
    )


def stage_evaluate_shields(
    cfg: Any,
    run_dir: Path,
    which: tuple[str, ...] = ("ann", "snn"),
    shields: tuple[str, ...] = ("stay", "best_safe", "pibt"),
) -> dict:
    """Every policy of ``which`` behind every shield of ``shields`` on the **test** jobs
    (``eval.test_jobs``, ``eval.test_seed``; reported numbers only).

    Writes ``shields.json`` (merged with an existing one) and ``shields.md``. Next to the job
    metrics each row has ``override_rate``: the shield's overrides per busy agent-step (summed
    over jobs): a shield that overrides most actions is a planner, not a learned policy.
    """
    from sdqn_torchrl.streams import eval_stream
    from sdqn_torchrl.training.guided import add_shield

    seed, jobs = eval_stream(cfg, "test")
    suffix = _suffix(getattr(cfg.eval, "output_suffix", ""))
    path = run_dir / f"shields{suffix}.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    results = data.setdefault("results", {})
    actor = teacher_path = None
    if set(which) - {"pibt"}:
        teacher_path = trained_ann_path(cfg, run_dir)
        actor = make_qvalue_actor(load_qnet(cfg, teacher_path), cfg.env.num_actions)
    for name in which:
        if name == "ann":
            policy = actor
        elif name == "student":
            policy = make_qvalue_actor(load_qnet(cfg, run_dir / "student.pt"), cfg.env.num_actions)
        elif name == "snn":
            policy = to_spiking_policy(actor, snn=load_snn(cfg, run_dir))
        elif name == "pibt":  # the planner itself on the same jobs: the baseline row
            from sdqn_torchrl.modules.pibt import PIBTPolicy

            policy = PIBTPolicy(cfg.env.layout, seed=cfg.seed)
        else:
            raise ValueError(f"policy must be 'ann', 'student', 'snn' or 'pibt', got {name!r}")
        for shield in shields if name != "pibt" else ("none",):
            fallback, age = _shield_spec(cfg, shield)
            seed_everything(seed)
            env = make_eval_env(cfg, safety_filter=False, stream="test")
            if fallback != "none":
                kwargs = {"pibt_age_fallback": age} if fallback == "pibt" else {}
                env = add_shield(env, fallback, **kwargs)
            metrics = evaluate_policy(
                env,
                policy,
                seed=seed,
                progress=cfg.progress,
                max_agent_actions=cfg.eval.max_agent_actions,
                detect_cycles=name != "pibt",  # the planner keeps priorities: not a function
            )
            summary = metrics.summary()
            busy_steps = sum(metrics.agent_actions)
            summary["override_rate"] = (
                sum(metrics.safety_overrides) / busy_steps if busy_steps else float("nan")
            )
            if name != "pibt":
                summary.update(_checkpoint_record(_policy_file(name, run_dir, teacher_path)))
            summary.update(
                fallback=fallback,
                pibt_age_fallback=age,
                job_stream={"stream": "test", "test_seed": int(cfg.eval.test_seed), "jobs": jobs},
            )
            results.setdefault(name, {})[shield] = {**summary, "jobs_detail": metrics.to_dict()}
    atomic_write_json(path, data, default=float)
    atomic_write_text(run_dir / f"shields{suffix}.md", shields_table(data))
    return data


def _policy_file(name: str, run_dir: Path, teacher_path: Path) -> Path:
    """The weights file behind policy ``name``: the trained ANN, or the student (for
    ``student`` and ``snn``, whose settings name their source in ``snn.json``)."""
    if name == "student":
        return run_dir / "student.pt"
    if name == "snn":
        settings = json.loads((run_dir / "snn.json").read_text())
        return run_dir / settings["source"]
    return teacher_path


def shields_table(data: dict) -> str:
    """Markdown table of a ``shields.json``."""
    lines = [
        "| policy | shield | jobs | completion | finished | action length | makespan | "
        "override rate (per busy agent-step) | collisions / job |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for policy, by_shield in data.get("results", {}).items():
        for shield, m in by_shield.items():
            lines.append(
                f"| {policy} | {shield} | {m['jobs']} | {100 * m['completion_degree']:.2f}% | "
                f"{round(m['finished_fraction'] * m['jobs'])}/{m['jobs']} | "
                f"{m['action_length']:.1f} | {m['makespan']:.1f} | "
                f"{100 * m['override_rate']:.2f}% | {m['collisions']:.1f} |"
            )
    return "\n".join(lines) + "\n"
