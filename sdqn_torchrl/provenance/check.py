"""Checking ``results/``: every file accounted for by a command or an archive record; documents
cite only files that exist."""

from __future__ import annotations

import fnmatch
import json
import re
import subprocess
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sdqn_torchrl.provenance.archive import ARCHIVE_NAME, verify_archive
from sdqn_torchrl.provenance.commands import _abs, _mentions, _norm, command_outputs

__all__ = ["MANIFEST_NAME", "check_results", "check_doc_links"]

#: per results folder: the files and the commands that wrote them (hand-maintained YAML)
MANIFEST_NAME = "MANIFEST.yaml"


def _load_manifest(path: Path) -> tuple[dict[str, Any] | None, list[str]]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        return None, [f"{path}: not valid YAML ({err})"]
    if not isinstance(data, dict):
        return None, [f"{path}: expected a mapping with docs: and commands:"]
    problems = []
    unknown = set(data) - {"docs", "scripts", "commands"}
    if unknown:
        problems.append(
            f"{path}: unknown key(s) {sorted(unknown)} (allowed: docs, scripts, commands)"
        )
    for key in ("docs", "scripts"):
        if not isinstance(data.get(key, []), list):
            problems.append(f"{path}: {key} must be a list of file names")
    commands = data.get("commands", [])
    if not isinstance(commands, list):
        problems.append(f"{path}: commands must be a list of {{run, writes}} entries")
        commands = []
    for i, entry in enumerate(commands):
        if not isinstance(entry, dict) or "run" not in entry or "writes" not in entry:
            problems.append(f"{path}: commands[{i}] needs run: <command> and writes: [files]")
            continue
        extra = set(entry) - {"run", "writes", "note", "copied_from"}
        if extra:
            problems.append(f"{path}: commands[{i}] unknown key(s) {sorted(extra)}")
        if not isinstance(entry["writes"], list) or not entry["writes"]:
            problems.append(f"{path}: commands[{i}].writes must be a non-empty list")
    return data, problems


def _git_ignored(paths: list[Path], root: Path) -> set[Path]:
    if not paths:
        return set()
    try:
        proc = subprocess.run(
            ["git", "-C", str(root), "check-ignore", "--stdin"],
            input="\n".join(str(p) for p in paths),
            capture_output=True,
            text=True,
            check=False,
        )
    except OSError:  # no git: every file counts
        return set()
    if proc.returncode not in (0, 1):
        return set()
    return {_abs(Path(line)) for line in proc.stdout.splitlines() if line}


def check_results(results_dir: str | Path = "results", root: str | Path = ".") -> list[str]:
    """Every problem of the provenance convention under ``results_dir`` (``[]``: compliant).

    Args:
        results_dir: the results tree.
        root: the repository root (commands run from there; scripts are looked up there).
    """
    root = _abs(Path(root))
    results = _abs(Path(results_dir))
    problems: list[str] = []
    files = [p for p in sorted(results.rglob("*")) if p.is_file() or p.is_symlink()]
    ignored = _git_ignored(files, root)
    files = [p for p in files if _abs(p) not in ignored]
    if not (results / MANIFEST_NAME).is_file():
        problems.append(f"{results / MANIFEST_NAME}: missing (it covers the top-level files)")
    for link in (p for p in files if p.is_symlink()):
        target = link.resolve()
        if not target.is_file() or results not in target.parents:
            problems.append(
                f"{_norm(str(link), root)}: a symbolic link must point at a file inside results/"
            )
    accounted: set[Path] = set()
    for archive in sorted(results.rglob(ARCHIVE_NAME)):
        problems += verify_archive(archive.parent)
        accounted.add(_abs(archive))
        try:
            record = json.loads(archive.read_text())
        except ValueError:
            continue
        accounted |= {_abs(archive.parent / rel) for rel in record.get("files", {})}
    # README.md anywhere: the folder's prose and its commands (house style), written by hand
    accounted |= {_abs(p) for p in files if p.name == "README.md"}
    manifests = sorted(p.parent for p in results.rglob(MANIFEST_NAME))
    for folder in manifests:
        data, found = _load_manifest(folder / MANIFEST_NAME)
        problems += found
        accounted.add(_abs(folder / MANIFEST_NAME))
        if data is None:
            continue
        for key, suffixes in (("docs", (".md",)), ("scripts", (".sh", ".py"))):
            for name in data.get(key, []) or []:
                path = folder / str(name)
                if not path.is_file():
                    problems.append(f"{path}: listed in {key} but missing")
                elif path.suffix not in suffixes:
                    problems.append(
                        f"{path}: {key} are {'/'.join(suffixes)} files written by hand; "
                        "a result file needs the command that wrote it"
                    )
                accounted.add(_abs(path))
        for entry in data.get("commands", []) or []:
            if not isinstance(entry, dict) or not isinstance(entry.get("writes"), list):
                continue
            command = " ".join(str(entry.get("run", "")).split())
            patterns, problem = command_outputs(command, root)
            for name in entry["writes"]:
                path = folder / str(name)
                rel = _norm(str(path), root)
                where = f"{rel} (written by `{command[:80]}{'...' * (len(command) > 80)}`)"
                if not (path.is_file() or path.is_symlink()):
                    problems.append(f"{where}: listed in {MANIFEST_NAME} but missing")
                    continue
                accounted.add(_abs(path))
                if problem:
                    problems.append(f"{where}: {problem}")
                elif patterns is None:
                    if not _mentions(command, rel, root):
                        problems.append(f"{where}: the command does not name this path")
                elif not any(fnmatch.fnmatch(rel, pat) for pat in patterns):
                    shown = ", ".join(patterns[:6]) + (", ..." if len(patterns) > 6 else "")
                    problems.append(f"{where}: that command writes {shown}, not this path")
    for path in files:
        if _abs(path) in accounted:
            continue
        covering = [m for m in manifests if m == path.parent or m in path.parents]
        owner = covering[-1] / MANIFEST_NAME if covering else results / MANIFEST_NAME
        problems.append(
            f"{_norm(str(path), root)}: no command accounts for it (list it in {_norm(str(owner), root)} "
            "with the command that wrote it, or archive it with sdqn-archive)"
        )
    return problems


_RESULT_PATH = re.compile(r"results/[A-Za-z0-9_./-]*[A-Za-z0-9_-]\.[A-Za-z0-9]+")
_LINK = re.compile(r"\]\(([^)#\s]+)\)")


def check_doc_links(docs: Iterable[str | Path], root: str | Path = ".") -> list[str]:
    """Files a markdown document cites that do not exist.

    Checked: repository-relative paths ``results/...<name>.<ext>`` anywhere in the text and
    relative markdown links ``[text](path)`` (resolved against the document's folder).
    Paths with ``<``, ``*`` or ``{`` (patterns, placeholders) are skipped, and so are paths
    marked with a dagger right after them (```results/x/y.csv`†``: a file removed on purpose,
    the document says where it went).
    """
    root = Path(root)
    problems = []
    for doc in docs:
        doc = Path(doc)
        text = doc.read_text()
        cited = {
            (root / m.group(0), m.group(0))
            for m in _RESULT_PATH.finditer(text)
            if "\u2020" not in text[m.end() : m.end() + 2]  # "path`†": marked as gone on purpose
        }
        cited |= {
            (doc.parent / m, m)
            for m in _LINK.findall(text)
            if "://" not in m and not m.startswith("mailto:")
        }
        for path, shown in sorted(cited, key=lambda x: x[1]):
            if any(c in shown for c in "<*{"):
                continue
            if not path.exists():
                problems.append(f"{doc}: cites {shown}, which does not exist")
    return problems
