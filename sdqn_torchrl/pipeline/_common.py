"""Helpers the pipeline stages share: output suffixes and which file a result came from."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from torch import nn

from sdqn_torchrl._io import file_sha256
from sdqn_torchrl.training.policy_files import load_qnet

__all__: list[str] = []


def checkpoint_record(path: Path) -> dict:
    """Which trained ANN a reported number came from: file name and SHA-256."""
    return {"checkpoint": path.name, "checkpoint_sha256": file_sha256(path)}


def output_suffix(value: str | None) -> str:
    value = str(value or "")
    if value and not all(c.isalnum() or c in "_-." for c in value):
        raise ValueError(f"output_suffix={value!r} may hold only letters, digits, '_', '-' and '.'")
    return value


def load_qnet_student(cfg: Any, run_dir: Path) -> nn.Module | None:
    path = run_dir / "student.pt"
    return load_qnet(cfg, path) if path.exists() else None


def policy_file(name: str, run_dir: Path, teacher_path: Path) -> Path:
    """The weights file behind policy ``name``: the trained ANN, or the student (for
    ``student`` and ``snn``, whose settings name their source in ``snn.json``)."""
    if name == "student":
        return run_dir / "student.pt"
    if name == "snn":
        settings = json.loads((run_dir / "snn.json").read_text())
        return run_dir / settings["source"]
    return teacher_path
