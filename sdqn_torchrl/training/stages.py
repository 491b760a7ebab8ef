"""The training side of the pipeline after ``sdqn-train``: collect -> distill.

Each stage reads the artefacts of the previous ones from a run directory and writes its own next
to them (the stages after these, convert / evaluate / export, are in
:mod:`sdqn_torchrl.pipeline`). Artefacts::

    run_dir/policy_best.pt, policy.pt trained ANN (train stage): selected on the validation jobs,
                                      and the last weights; ``source_checkpoint`` chooses
    run_dir/trajectories/             visited states + teacher Q-values (collect)
    run_dir/student.pt, distill.json  bias-free distilled student (distill)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from sdqn_torchrl._io import atomic_torch_save, atomic_write_json, file_sha256
from sdqn_torchrl.training.collect import (
    collect_trajectories,
    dataset_settings,
    load_split,
)
from sdqn_torchrl.training.dqn import make_qvalue_actor
from sdqn_torchrl.training.extra_states import extra_training_states
from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path

__all__ = [
    "load_dataset_split",
    "read_lineage",
    "describe_lineage",
    "stage_collect",
    "stage_distill",
]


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
        quantize = _distill_quantize(cfg)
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
            quantize=quantize,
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
                "quantized": quantize,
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
