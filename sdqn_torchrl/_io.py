"""Crash-safe file writes: a reader sees the old file or the new one, never half of one.

Every artefact a later stage or a resumed run reads (policy files, ``eval.csv``, JSON summaries,
dataset metadata) goes through :func:`atomic_write`: the bytes land in a temporary file next to
the destination, are flushed and fsync'ed, and the temporary file is renamed over the destination
(:func:`os.replace` is atomic on POSIX and Windows within one file system). A ``kill -9`` in the
middle leaves at most a stray ``.<name>.tmp-*`` file, which the next write of the same name
removes.

:func:`tree_digest` / :func:`verify_tree` record and check the size and SHA-256 of every file
of a directory (used for training checkpoints, see
:mod:`sdqn_torchrl.training.checkpointing`).

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write_text(d / "a.json", '{"x": 1}')
>>> (d / "a.json").read_text()
'{"x": 1}'
>>> digest = tree_digest(d)
>>> verify_tree(d, digest)
[]
>>> _ = (d / "a.json").write_text("{")
>>> verify_tree(d, digest)
['a.json: 1 bytes, expected 8 (truncated or rewritten)']
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_write_csv",
    "atomic_torch_save",
    "atomic_savefig",
    "fsync_dir",
    "fsync_tree",
    "file_sha256",
    "tree_digest",
    "verify_tree",
]


def fsync_dir(path: str | Path) -> None:
    """Flush a directory entry (a rename or a new file) to disk; a no-op where unsupported."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_tree(root: str | Path) -> None:
    """fsync every file and directory below ``root`` (before publishing it by a rename)."""
    root = Path(root)
    for path in sorted(root.rglob("*")):
        if path.is_file():
            with open(path, "rb") as f:
                os.fsync(f.fileno())
    for path in sorted((p for p in root.rglob("*") if p.is_dir()), reverse=True):
        fsync_dir(path)
    fsync_dir(root)


def _clean_stale(path: Path) -> None:
    # temporaries of this name left by a killed writer
    for stale in path.parent.glob(f".{path.name}.tmp-*"):
        with contextlib.suppress(OSError):
            stale.unlink()


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` atomically when the block exits cleanly.

    On an exception inside the block the temporary file is removed and ``path`` is untouched.

    Args:
        path: destination file; its parent directory is created.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        **open_kwargs: forwarded to :func:`open` (``newline=``, ``encoding=``).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale(path)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:12]}")
    if mode == "w":
        open_kwargs.setdefault("encoding", "utf-8")
    try:
        with open(tmp, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_write_json(path: str | Path, obj: Any, **dump_kwargs: Any) -> None:
    """``json.dumps(obj, **dump_kwargs)`` to ``path`` atomically (``indent=2`` by default)."""
    dump_kwargs.setdefault("indent", 2)
    atomic_write_text(path, json.dumps(obj, **dump_kwargs))


def atomic_write_csv(
    path: str | Path, rows: Iterable[Mapping[str, Any]], fieldnames: list[str], **kwargs: Any
) -> None:
    """Rows as CSV (a header, then one line per row) to ``path`` atomically."""
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=fieldnames, **kwargs)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """:func:`torch.save` to ``path`` atomically."""
    import torch

    with atomic_write(path, "wb") as f:
        torch.save(obj, f)


def atomic_savefig(fig: Any, path: str | Path, **kwargs: Any) -> None:
    """``fig.savefig`` to ``path`` atomically (the format comes from ``path``'s suffix)."""
    path = Path(path)
    kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_write(path, "wb") as f:
        fig.savefig(f, **kwargs)


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in chunks (read-only: never opens for writing)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def tree_digest(
    root: str | Path, exclude: Callable[[str], bool] | None = None
) -> dict[str, dict[str, Any]]:
    """``{relative posix path: {"size": bytes, "sha256": hex}}`` of every file below ``root``."""
    root = Path(root)
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file():
            continue
        rel = path.relative_to(root).as_posix()
        if exclude is not None and exclude(rel):
            continue
        out[rel] = {"size": path.stat().st_size, "sha256": file_sha256(path)}
    return out


def verify_tree(root: str | Path, digest: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Compare ``root`` with a :func:`tree_digest`; return one line per damaged file (or ``[]``).

    Sizes are compared first (cheap, catches truncation), checksums after. Files not in the
    digest are ignored. Reads only.
    """
    root = Path(root)
    problems = []
    for rel, record in digest.items():
        path = root / rel
        if not path.is_file():
            problems.append(f"{rel}: missing")
            continue
        size = path.stat().st_size
        if size != record["size"]:
            problems.append(
                f"{rel}: {size} bytes, expected {record['size']} (truncated or rewritten)"
            )
        elif file_sha256(path) != record["sha256"]:
            problems.append(f"{rel}: checksum mismatch (contents changed)")
    return problems
