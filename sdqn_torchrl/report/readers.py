"""Reading what earlier commands wrote (conversion CSVs, evaluations, ``eval.csv``), and the
markdown cells the report shows them in."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = [
    "NOT_RUN",
    "architecture_rows",
    "read_conversion",
    "read_evaluations",
    "read_eval_csv",
    "run_dirs",
]


NOT_RUN = "not run"
# preference order; conversion_table2_multi.csv: the protocol's Table II sweep (results/protocol_1agv)
_CONVERSION_FILES = ("conversion_full.csv", "conversion.csv", "conversion_table2_multi.csv")


# ------------------------------------------------------------------ readers
def architecture_rows(
    in_channels: int = 5, num_actions: int = 5, grid_shape: Sequence[int] = (16, 16)
) -> tuple[list[dict], int]:
    """Table I from the model: one row per conv layer (components, output shape, parameters).

    Returns ``(rows, total parameters)``. Shapes come from a forward pass with hooks, so they are
    the network's, not a transcription.

    Examples:
        >>> rows, total = architecture_rows()
        >>> len(rows), rows[0]["shape"], rows[-1]["shape"]
        (9, '32x16x16', '5x1x1')
    """
    from sdqn_torchrl.modules import PaperQNet

    net = PaperQNet(in_channels, num_actions, tuple(grid_shape)).eval()
    layers = list(net.net)
    shapes: dict[int, tuple[int, ...]] = {}
    hooks = [
        m.register_forward_hook(lambda mod, inp, out, i=i: shapes.__setitem__(i, out.shape[1:]))
        for i, m in enumerate(layers)
    ]
    with torch.no_grad():
        net(torch.zeros(1, in_channels, *grid_shape))
    for h in hooks:
        h.remove()
    rows: list[dict] = []
    for i, m in enumerate(layers):
        if isinstance(m, nn.Conv2d):
            k = "x".join(str(s) for s in m.kernel_size)
            rows.append(
                {
                    "layer": len(rows) + 1,
                    "components": f"{k} Conv",
                    "shape": "x".join(str(s) for s in shapes[i]),
                    "params": sum(p.numel() for p in m.parameters()),
                }
            )
        elif isinstance(m, nn.AvgPool2d) and rows:
            rows[-1]["components"] += " + AvgPool"
            rows[-1]["shape"] = "x".join(str(s) for s in shapes[i])
    return rows, sum(p.numel() for p in net.parameters())


def _conversion_file(run: Path) -> Path | None:
    for name in _CONVERSION_FILES:
        if (run / name).is_file():
            return run / name
    return None


def read_conversion(run: Path, timesteps: int = 4, spike_mode: str = "multi") -> dict:
    """``{"scale": {(network, k): cr}, "timesteps": {network: [(T, cr), ...]}, "file": path}``
    from a run's conversion CSV (``conversion_full.csv`` preferred, then ``conversion.csv``, then
    ``conversion_table2_multi.csv``)."""
    path = _conversion_file(run)
    if path is None:
        return {}
    out: dict[str, Any] = {"scale": {}, "timesteps": {}, "file": str(path)}
    with path.open() as f:
        for r in csv.DictReader(f):
            if r["spike_mode"] != spike_mode:
                continue
            if r["sweep"] == "scale" and int(r["timesteps"]) == timesteps:
                out["scale"][(r["network"], float(r["k"]))] = float(r["cr"])
            elif r["sweep"] == "timesteps":
                out["timesteps"].setdefault(r["network"], []).append(
                    (int(r["timesteps"]), float(r["cr"]))
                )
    return out


def read_evaluations(run: Path) -> list[dict]:
    """Job-metric rows of a run: ``shields.json`` (policy x shield, written by
    ``benchmarks/fleet_eval.py``) and ``evaluation.json`` / ``evaluation_*.json`` (``sdqn-eval``,
    with ``eval.output_suffix``)."""
    rows: list[dict] = []
    shields = run / "shields.json"
    if shields.is_file():
        data = json.loads(shields.read_text())
        for policy, by_shield in data.get("results", {}).items():
            for shield, m in by_shield.items():
                rows.append({"policy": policy, "shield": shield, **m, "file": str(shields)})
    # evaluation_<suffix>.json: sdqn-eval eval.output_suffix=_<suffix> (one per policy / filter)
    for ev in [run / "evaluation.json", *sorted(run.glob("evaluation_*.json"))]:
        if not ev.is_file():
            continue
        for policy, m in json.loads(ev.read_text()).items():
            shield = (
                m.get("safety_fallback", "stay") if m.get("safety_filter") else "none"
            )  # evaluation.json of sdqn-eval: the paper's stop filter unless said otherwise
            rows.append(
                {
                    "policy": policy,
                    "shield": shield,
                    **{k: v for k, v in m.items() if k != "jobs_detail"},
                    "file": str(ev),
                }
            )
    return rows


def read_eval_csv(path: Path) -> list[dict]:
    """The rows of a training run's ``eval.csv`` (numbers as floats)."""
    rows = []
    with Path(path).open() as f:
        for r in csv.DictReader(f):
            rows.append({k: _num(v) for k, v in r.items()})
    return rows


def _num(value: str):
    try:
        return float(value)
    except (TypeError, ValueError):
        return value


def _fmt(value, pct: bool = False, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, str):
        return value
    return f"{100 * value:.{digits}f}" if pct else f"{value:,.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _architecture_of(run: Path) -> dict | None:
    for name in ("student.pt", "policy.pt"):
        path = run / name
        if path.is_file():
            payload = torch.load(path, map_location="cpu", weights_only=True)
            arch = payload.get("architecture", {})
            params = sum(v.numel() for v in payload["state_dict"].values())
            return {"file": str(path), "in_channels": arch.get("in_channels"), "params": params}
    return None


def run_dirs(entry: Any) -> list[Path]:
    """The run directories of one ``fleet_runs`` entry: ``null``, a path, or a list of paths
    (newest first: a file is read from the first directory that has it, and job rows of a
    later directory fill only the (policy, shield) pairs the earlier ones lack).

    Examples:
        >>> [str(p) for p in run_dirs(["runs/v2", "results/v1"])], run_dirs(None)
        (['runs/v2', 'results/v1'], [])
    """
    if not entry:
        return []
    if isinstance(entry, (str, Path)):
        return [Path(entry)]
    return [Path(p) for p in entry if p]


def _first_file(entry: Any) -> Path | None:
    """The first existing file of an ``eval_csv`` entry (a path or a list of them, newest first)."""
    return next((p for p in run_dirs(entry) if p.is_file()), None)


def _first_with(dirs: list[Path], *names: str) -> Path | None:
    """The first directory of ``dirs`` holding one of ``names``."""
    return next((d for d in dirs if any((d / n).is_file() for n in names)), None)


def _evaluations(dirs: list[Path]) -> list[dict]:
    rows, seen = [], set()
    for d in dirs:
        if not d.is_dir():
            continue
        for r in read_evaluations(d):
            key = (r["policy"], r["shield"])
            if key not in seen:
                seen.add(key)
                rows.append(r)
    return rows


def _fleet_runs(cfg) -> list[tuple[str, Path]]:
    out = []
    for agvs, entry in cfg.fleet_runs.items():
        run = _first_with(run_dirs(entry), "student.pt", "policy.pt")
        if run is not None:
            out.append((f"{agvs} AGV", run))
    return out
