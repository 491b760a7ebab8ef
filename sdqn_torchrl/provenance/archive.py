"""Archiving a run's artefacts into a results folder, with SHA-256 and provenance."""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from sdqn_torchrl._io import atomic_write_bytes, atomic_write_json, file_sha256

__all__ = ["ARCHIVE_NAME", "archive_files", "forget_archived", "verify_archive"]

#: per results folder: what :func:`archive_files` copied in, with SHA-256 and source
ARCHIVE_NAME = "ARCHIVE.json"
_ARCHIVE_FORMAT = 1


# ----------------------------------------------------------------------------- archiving


def _safe_relative(name: str) -> PurePosixPath:
    rel = PurePosixPath(name.replace(os.sep, "/"))
    if not name or rel.is_absolute() or ".." in rel.parts or str(rel) in ("", "."):
        raise ValueError(
            f"files entry {name!r} must be a path relative to source= without '..' "
            "(e.g. eval.csv or export/speck_report.md)"
        )
    return rel


def _run_metadata(source: Path) -> dict[str, Any]:
    meta: dict[str, Any] = {}
    config = source / "config.json"
    if config.is_file():
        try:
            meta["config"] = json.loads(config.read_text())
        except ValueError:
            meta["config_sha256"] = file_sha256(config)
    overrides = source / ".hydra" / "overrides.yaml"
    if overrides.is_file():
        import yaml

        meta["overrides"] = yaml.safe_load(overrides.read_text()) or []
    return meta


def archive_files(
    source: str | Path,
    out: str | Path,
    files: Sequence[str],
    *,
    command: str | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Copy named artefacts of a run into a results folder and record where they came from.

    Each entry of ``files`` is a path relative to ``source`` and lands at the same relative path
    below ``out`` (no renaming: ``eval.csv`` stays ``eval.csv``; two runs' ``eval.csv`` go to
    two folders). Every copy is atomic. ``out/ARCHIVE.json`` gains one record per file (source
    file, SHA-256, size, the command line, UTC time) and one per source run (its
    ``config.json`` and Hydra overrides when present); records of earlier archives into the
    same folder are kept.

    Args:
        source: the run directory (read only).
        out: the results folder (created).
        files: relative paths inside ``source``.
        command: the command line to record (the app passes its own ``sys.argv``).
        overwrite: replace a file of ``out`` whose bytes differ from the source's. Without it
            that is an error (an archive never silently changes a committed result).

    Returns:
        The updated ``ARCHIVE.json`` content.

    Raises:
        FileNotFoundError: ``source`` is not a directory, or a named file is missing there.
        ValueError: an unsafe or empty ``files`` entry, a directory named as a file, or a
            destination holding different bytes (without ``overwrite``).
    """
    source = Path(source).resolve()
    out = Path(out)
    if not source.is_dir():
        raise FileNotFoundError(
            f"source={str(source)!r} is not a directory: point source= at the run directory "
            "whose artefacts you archive"
        )
    if not files:
        raise ValueError("files=[...] is empty: name the run's files to archive, e.g. [eval.csv]")
    rels = [_safe_relative(str(f)) for f in files]
    if len(set(rels)) != len(rels):
        raise ValueError(f"files={list(files)} names a file twice")
    missing = [str(r) for r in rels if not (source / r).exists()]
    if missing:
        present = sorted(p.name for p in source.iterdir())
        raise FileNotFoundError(
            f"not in source={str(source)!r}: {', '.join(missing)} (it holds: {', '.join(present)})"
        )
    dirs = [str(r) for r in rels if (source / r).is_dir()]
    if dirs:
        raise ValueError(f"{', '.join(dirs)} in {source} is a directory: name its files")
    if out.resolve() == source or source in out.resolve().parents:
        raise ValueError(f"out={str(out)!r} is inside source={str(source)!r}")
    digests = {r: file_sha256(source / r) for r in rels}
    if not overwrite:
        clashes = [
            str(r) for r in rels if (out / r).is_file() and file_sha256(out / r) != digests[r]
        ]
        if clashes:
            raise ValueError(
                f"{', '.join(clashes)} already in {out} with other bytes: archive into another "
                "folder, or pass overwrite=true to replace them (the old record is replaced too)"
            )
    record_path = out / ARCHIVE_NAME
    record: dict[str, Any] = {"format": _ARCHIVE_FORMAT, "files": {}, "sources": {}}
    if record_path.is_file():
        record.update(json.loads(record_path.read_text()))
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    for rel in rels:
        data = (source / rel).read_bytes()
        atomic_write_bytes(out / rel, data)
        record["files"][str(rel)] = {
            "source": str(source),
            "source_file": str(rel),
            "sha256": digests[rel],
            "size": len(data),
            "command": command,
            "archived_at": now,
        }
    record["sources"][str(source)] = _run_metadata(source)
    record["files"] = dict(sorted(record["files"].items()))
    atomic_write_json(record_path, record, sort_keys=False)
    return record


def forget_archived(out: str | Path, files: Sequence[str]) -> dict[str, Any]:
    """Drop records from ``out/ARCHIVE.json`` (the files stay), e.g. once a command rewrites them
    in place and ``MANIFEST.yaml`` lists that command instead. ``ARCHIVE.json`` is removed when
    no record is left.

    Raises:
        FileNotFoundError: ``out`` has no ``ARCHIVE.json``.
        ValueError: a name that ``ARCHIVE.json`` does not record.
    """
    path = Path(out) / ARCHIVE_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: nothing was archived into {out}")
    record = json.loads(path.read_text())
    unknown = [str(f) for f in files if str(f) not in record.get("files", {})]
    if unknown:
        raise ValueError(
            f"{', '.join(unknown)} not recorded in {path} (it records: "
            f"{', '.join(record.get('files', {})) or 'nothing'})"
        )
    for name in files:
        del record["files"][str(name)]
    used = {entry["source"] for entry in record["files"].values()}
    record["sources"] = {k: v for k, v in record.get("sources", {}).items() if k in used}
    if record["files"]:
        atomic_write_json(path, record, sort_keys=False)
    else:
        path.unlink()
    return record


def verify_archive(folder: str | Path) -> list[str]:
    """Problems of ``folder/ARCHIVE.json``: files missing or changed since they were archived."""
    folder = Path(folder)
    path = folder / ARCHIVE_NAME
    if not path.is_file():
        return []
    try:
        record = json.loads(path.read_text())
    except ValueError as err:
        return [f"{path}: not valid JSON ({err})"]
    problems = []
    for rel, entry in record.get("files", {}).items():
        target = folder / rel
        if not target.is_file():
            problems.append(f"{target}: archived in {ARCHIVE_NAME} but missing")
        elif file_sha256(target) != entry.get("sha256"):
            problems.append(
                f"{target}: bytes differ from the archived SHA-256 (edited after archiving?)"
            )
    return problems
