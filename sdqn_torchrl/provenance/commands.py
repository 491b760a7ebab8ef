"""Where a command line writes: the ``sdqn-*`` apps' outputs, a benchmark's ``--out``."""

from __future__ import annotations

import fnmatch
import os
import re
import shlex
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

__all__ = ["command_outputs"]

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
