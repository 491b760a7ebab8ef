"""Provenance of committed results: archive a run's artefacts, check every file's command.

The convention (checked by ``tests/test_results_manifest.py``; the README's "Results" section
shows it to users):

* A **results folder** is a directory under ``results/`` holding a ``MANIFEST.yaml``; it covers
  every file below it that no deeper ``MANIFEST.yaml`` covers (``results/MANIFEST.yaml`` covers
  the top-level files). The manifest lists each file with the command that wrote it::

      docs: [HISTORY.md]              # prose written by hand (README.md counts everywhere)
      scripts: [fleet_stages.sh]      # committed code kept next to the results it produced
      commands:
        - run: sdqn-convert experiment=guided_8agv source=results/fleet_8agv ...
          writes: [conversion.csv, conversion.md, cr_vs_timesteps.png, snn.json]
          note: optional free text (when, where, load)
          copied_from: optional; see below

  ``run`` is one concrete command line, run from the repository root, no shell variables; a
  ``<placeholder>`` may stand for an input that is gone (``sdqn-compare <run> --out results/x``)
  but never for where the command writes. ``writes`` are paths relative to the manifest's folder.
  A symbolic link (``policy.pt`` -> ``train/policy_best.pt``, the input name the stages read) is
  listed with its ``ln -s`` command and must point at a file inside ``results/``.
* ``copied_from`` marks files of runs made before this convention whose run directory is gone:
  the command ran in ``copied_from`` and the file was copied from there unchanged, under the
  name and relative path that ``run`` (the same command pointed at this folder) writes. New
  results never use it: they are written in place or archived. A file that was *renamed*
  (a suffix added by hand) cannot be listed at all; it was removed (``results/HISTORY.md``).
* Files a command wrote elsewhere (a run directory outside ``results/``) are brought in by
  :func:`archive_files` (``sdqn-archive``), which copies them under their original relative
  path and records their provenance in that folder's ``ARCHIVE.json``: the source path, the
  SHA-256 and size of each file, the run's ``config.json`` and Hydra overrides, the archive
  command line and the time. Archived files need no manifest entry.

:func:`check_results` verifies, for every file on disk under ``results/`` (files git ignores
excepted): it is accounted for (listed in its manifest, or in an ``ARCHIVE.json`` with an
unchanged SHA-256, or a ``README.md`` / ``MANIFEST.yaml`` / ``ARCHIVE.json``); every listed file
exists; and a listed file sits at a path its command writes. Where a command writes is derived
from the command line itself (:func:`command_outputs`): the ``sdqn-*`` apps from their
``source=`` / ``hydra.run.dir=`` / ``resume=`` / suffix overrides and the names each stage
writes, a benchmark from its ``--out`` (or that option's default in the script), any other
command only if the file's path appears in it. A renamed copy
(``cp run/eval.csv results/x/train_eval.csv``) therefore fails: ``sdqn-train ...
hydra.run.dir=run`` writes ``run/eval.csv``. :func:`check_doc_links` checks that documents cite
only files that exist (a path followed by a dagger marks a file removed on purpose).

>>> import tempfile, pathlib
>>> run, out = (pathlib.Path(tempfile.mkdtemp()) for _ in range(2))
>>> _ = (run / "eval.csv").write_text("frames,completion_degree\\n128,0.0\\n")
>>> record = archive_files(run, out, ["eval.csv"], command="sdqn-archive ...")
>>> sorted(record["files"])
['eval.csv']
>>> (out / "eval.csv").read_text() == (run / "eval.csv").read_text()
True
>>> verify_archive(out)
[]
"""

from __future__ import annotations

import datetime
import fnmatch
import json
import os
import re
import shlex
import subprocess
from collections.abc import Iterable, Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from sdqn_torchrl._io import atomic_write_bytes, atomic_write_json, file_sha256

__all__ = [
    "ARCHIVE_NAME",
    "MANIFEST_NAME",
    "archive_files",
    "forget_archived",
    "verify_archive",
    "command_outputs",
    "check_results",
    "check_doc_links",
]

#: per results folder: the files and the commands that wrote them (hand-maintained YAML)
MANIFEST_NAME = "MANIFEST.yaml"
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


# ----------------------------------------------------------------------------- commands

_TRAIN_OUTPUTS = (
    "eval.csv",
    "learning_curve.png",
    "config.json",
    "summary.json",
    "policy.pt",
    "policy_best.pt",
    "train.log",
    "logs/*",
    "checkpoints/*",
)
_DISTILL_OUTPUTS = ("trajectories/*", "student.pt", "distill.json", "distill.log")
_EXPORT_OUTPUTS = (
    "export/speck_report.md",
    "export/energy.md",
    "export/export.json",
    "export/policy.nir",
)
_APP_MODULES = {
    "sdqn_torchrl.apps.train": "sdqn-train",
    "sdqn_torchrl.apps.report": "sdqn-report",
    "sdqn_torchrl.apps.rollout": "sdqn-rollout",
    "sdqn_torchrl.apps.compare": "sdqn-compare",
    "sdqn_torchrl.apps.archive": "sdqn-archive",
}
# wrappers that only change how a command runs, not what it writes
_WRAPPERS = {"nice": 1, "nohup": 0, "/usr/bin/time": 0, "time": 0, "env": 0}
_PLACEHOLDER = re.compile(r"<[A-Za-z0-9_ .-]+>")


def _convert_outputs(suffix: str) -> tuple[str, ...]:
    return (
        f"conversion{suffix}.csv",
        f"conversion{suffix}.md",
        f"cr_vs_timesteps{suffix}.png",
        f"snn{suffix}.json",
    )


def _split(command: str) -> list[str]:
    tokens = shlex.split(command, comments=True)
    while tokens:  # VAR=value prefixes and wrappers (nice -n 10, /usr/bin/time -v, nohup)
        head = tokens[0]
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", head):
            tokens = tokens[1:]
        elif head in _WRAPPERS:
            tokens = tokens[1:]
            while tokens and tokens[0].startswith("-"):
                tokens = tokens[1 + (_WRAPPERS[head] if tokens[0] == "-n" else 0) :]
        else:
            break
    return tokens


def _overrides(tokens: Iterable[str]) -> dict[str, str]:
    out = {}
    for tok in tokens:
        if "=" in tok and not tok.startswith("-"):
            key, value = tok.split("=", 1)
            out[key.lstrip("+")] = value
    return out


def _norm(path: str, root: Path) -> str:
    # lexical only: a symbolic link is named by its own path, not its target's
    p = Path(os.path.normpath(path))
    if p.is_absolute():
        base = Path(os.path.abspath(root))
        if p != base and base not in p.parents:
            return p.as_posix()
        p = p.relative_to(base)
    return PurePosixPath(p.as_posix()).as_posix()


def _abs(path: Path) -> Path:
    return Path(os.path.abspath(path))


def _under(directory: str | None, names: Iterable[str], root: Path) -> list[str]:
    if not directory:
        return []
    base = _norm(directory, root)
    return [f"{base}/{n}" if base != "." else n for n in names]


def _stage_outputs(app: str, ov: dict[str, str]) -> tuple[str, ...]:
    if app == "sdqn-distill":
        return _DISTILL_OUTPUTS
    if app == "sdqn-convert":
        return _convert_outputs(ov.get("convert.output_suffix", ""))
    if app == "sdqn-eval":
        names = [f"evaluation{ov.get('eval.output_suffix', '')}.json"]
        shields = ov.get("eval.shields", "").strip("[] ")
        if shields:
            names = ["shields.json", "shields.md"]
        return tuple(names)
    if app == "sdqn-export":
        return _EXPORT_OUTPUTS
    return ()


def _script_default_out(script: Path) -> str | None:
    try:
        text = script.read_text()
    except OSError:
        return None
    match = re.search(r"""["']--out["'][^)]*?default=(?:Path\()?["']([^"']+)["']""", text, re.S)
    return match.group(1) if match else None


def command_outputs(command: str, root: str | Path = ".") -> tuple[list[str] | None, str | None]:
    """Where a command line writes: ``(patterns, problem)``.

    A ``<placeholder>`` is accepted in the inputs (``sdqn-compare <run> --out results/x``)
    and rejected where it decides the output (``sdqn-eval source=<run>``).

    ``patterns`` are repository-relative POSIX paths (``fnmatch`` patterns for directories a
    command fills, e.g. ``runs/x/checkpoints/*``), or ``None`` when the command names no
    output this function can derive (then only paths that appear in the command count, see
    :func:`check_results`). ``problem`` is a reason the command line itself is unusable
    (a shell variable, a script that is not in the repository, no output directory named).

    >>> command_outputs("sdqn-convert experiment=guided_1agv source=results/x convert.output_suffix=_full")[0]
    ['results/x/conversion_full.csv', 'results/x/conversion_full.md', 'results/x/cr_vs_timesteps_full.png', 'results/x/snn_full.json']
    >>> command_outputs("sdqn-train experiment=quickstart")[1]
    'sdqn-train writes to a dated outputs/ directory: name it with hydra.run.dir='
    """
    root = Path(root)
    patterns, problem = _command_outputs(command, root)
    if patterns and any(_PLACEHOLDER.search(p) for p in patterns):
        # a placeholder in an input (a run that is gone) is fine; in the output it is not
        return None, f"writes into a placeholder ({patterns[0]}): name the real directory"
    return patterns, problem


def _command_outputs(command: str, root: Path) -> tuple[list[str] | None, str | None]:
    if "$" in command:
        return None, "shell variable in the command: write it out"
    try:
        tokens = _split(command)
    except ValueError as err:
        return None, f"cannot parse the command ({err})"
    if not tokens:
        return None, "empty command"
    prog, args = tokens[0], tokens[1:]
    if prog in ("python", "python3") and args[:1] == ["-m"] and len(args) > 1:
        module, args = args[1], args[2:]
        prog = _APP_MODULES.get(module, f"python -m {module}")
    elif prog in ("python", "python3") and args:
        script, args = args[0], args[1:]
        if not (root / script).is_file():
            return None, f"{script} is not in the repository"
        out = None
        extra = []  # --out-<what> options (e.g. bench_training's --out-collectors) write too
        for i, tok in enumerate(args):
            if tok == "--out" and i + 1 < len(args):
                out = args[i + 1]
            elif tok.startswith("--out="):
                out = tok.split("=", 1)[1]
            elif tok.startswith("--out-") and "=" in tok:
                extra.append(tok.split("=", 1)[1])
            elif tok.startswith("--out-") and i + 1 < len(args):
                extra.append(args[i + 1])
        out = out or _script_default_out(root / script)
        if out is None and not extra:
            return None, None
        paths = []
        for path in ([out] if out is not None else []) + extra:
            path = _norm(path, root)
            stem = str(PurePosixPath(path).with_suffix(""))
            paths += [path, f"{stem}.*"]  # a benchmark may write <out>.md and <out>.csv
        return paths, None
    ov = _overrides(args)
    if prog == "sdqn-train":  # resume=<run dir> continues writing into that directory
        run_dir = ov.get("resume") or ov.get("hydra.run.dir")
        if not run_dir:
            return (
                None,
                "sdqn-train writes to a dated outputs/ directory: name it with hydra.run.dir=",
            )
        return _under(run_dir, _TRAIN_OUTPUTS, root), None
    if prog in ("sdqn-distill", "sdqn-convert", "sdqn-eval", "sdqn-export"):
        if "source" not in ov:
            return None, f"{prog} writes into source=: name it"
        return _under(ov["source"], _stage_outputs(prog, ov), root), None
    if prog == "sdqn-pipeline":
        run_dir = ov.get("source") or ov.get("hydra.run.dir")
        if not run_dir:
            return None, "sdqn-pipeline writes to a dated outputs/ directory: name hydra.run.dir="
        names = (
            *_TRAIN_OUTPUTS,
            *_DISTILL_OUTPUTS,
            *_convert_outputs(ov.get("convert.output_suffix", "")),
            f"evaluation{ov.get('eval.output_suffix', '')}.json",
            *_EXPORT_OUTPUTS,
            "pipeline_summary.md",
            "pipeline_headline.md",
            "stages.log",
        )
        return _under(run_dir, names, root), None
    if prog == "sdqn-report":
        return _under(ov.get("out_dir", "results/paper"), ("README.md", "*.png"), root), None
    if prog == "sdqn-rollout":
        stem = ov.get("rollout.out")
        if not stem:
            return None, "sdqn-rollout writes next to source=: name rollout.out="
        stem = _norm(stem, root)
        return [f"{stem}.png", f"{stem}.gif", f"{stem}.mp4"], None
    if prog == "sdqn-compare":
        if "--out" not in args or args.index("--out") + 1 >= len(args):
            return None, "sdqn-compare writes nothing without --out"
        stem = _norm(args[args.index("--out") + 1], root)
        return [f"{stem}.png", f"{stem}.md"], None
    if prog == "sdqn-archive":
        return None, "sdqn-archive records its files in ARCHIVE.json: no manifest entry needed"
    if fnmatch.fnmatch(PurePosixPath(prog).name, "fleet_stages*.sh"):
        # results/fleet_stages*.sh <agvs> <run dir> <test seed> [overrides]: the stage apps
        # (distill, convert, eval behind the shields, export) on <run dir>
        if not (root / prog).is_file():
            return None, f"{prog} is not in the repository"
        if len(args) < 3:
            return None, f"{prog} <agvs> <run dir> <test seed> [overrides]"
        names = [*_DISTILL_OUTPUTS, *_convert_outputs(""), "shields.json", "shields.md"]
        return _under(args[1], [*names, *_EXPORT_OUTPUTS], root), None
    if "/" in prog and not (root / prog).is_file():
        return None, f"{prog} is not in the repository"
    return None, None


def _mentions(command: str, path: str, root: Path) -> bool:
    """Whether ``path`` (repository-relative) appears in the command as a token or an option value."""
    try:
        tokens = shlex.split(command, comments=True)
    except ValueError:
        return False
    for tok in tokens:
        for candidate in (tok, tok.split("=", 1)[-1]):
            if candidate and _norm(candidate, root) == path:
                return True
    return False


# ----------------------------------------------------------------------------- checking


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


if __name__ == "__main__":  # python -m sdqn_torchrl.provenance [results dir]
    import sys

    found = check_results(sys.argv[1] if len(sys.argv) > 1 else "results")
    print("\n".join(found) or "results/: every file is accounted for")
    sys.exit(1 if found else 0)
