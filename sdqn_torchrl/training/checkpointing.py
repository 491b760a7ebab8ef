"""Resume helpers: verified checkpoints, find a run's last complete one, refuse a mismatch.

torchrl's :class:`~torchrl.checkpoint.Checkpoint` publishes a checkpoint by renaming a staging
directory, so a killed save never leaves a half-written ``checkpoint-<step>`` behind. It records
no sizes or checksums though, and its memory-mapped tensor loader re-extends a truncated file
with zeros: a damaged checkpoint would load silently (and be modified on disk).
:class:`VerifiedCheckpoint` adds an integrity file (``sdqn_integrity.json``: size and SHA-256 of
every file) written last, fsyncs the tree, and only then publishes it; :func:`verify_checkpoint`
checks it with read-only file access before torchrl opens anything, and :func:`resolve_resume`
falls back to the newest checkpoint that verifies.

>>> import tempfile, torch
>>> from pathlib import Path
>>> d = Path(tempfile.mkdtemp())
>>> path = VerifiedCheckpoint(model=torch.nn.Linear(2, 1)).save(d / "checkpoint-000000000001")
>>> verify_checkpoint(path)
[]
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import signal
import uuid
from pathlib import Path
from typing import Any

from torchrl.checkpoint import (
    Checkpoint,
    DumpLoadCheckpointAdapter,
    RunCheckpointer,
    resolve_checkpoint_path,
)
from torchrl.data import ReplayBuffer

from sdqn_torchrl._io import atomic_write_json, fsync_dir, fsync_tree, tree_digest, verify_tree

__all__ = [
    "CheckpointMismatchError",
    "EmptyAwareReplayBufferAdapter",
    "FinalStateRunCheckpointer",
    "INTEGRITY_FILE",
    "VerifiedCheckpoint",
    "verify_checkpoint",
    "resolve_resume",
]


log = logging.getLogger(__name__)

#: written inside each checkpoint after every other file: ``{"files": {rel: {size, sha256}}}``
INTEGRITY_FILE = "sdqn_integrity.json"
#: test hook: ``SDQN_FAULT_KILL_IN_SAVE=N`` SIGKILLs the process during its N-th checkpoint save
#: (after the payload is written, before the integrity file and the publishing rename)
FAULT_ENV = "SDQN_FAULT_KILL_IN_SAVE"
_ROTATED = re.compile(r"^checkpoint-(\d+)(\.torchrl)?$")


class CheckpointMismatchError(RuntimeError):
    """A checkpoint that cannot be loaded into this run; the message says what differs."""


class EmptyAwareReplayBufferAdapter(DumpLoadCheckpointAdapter):
    """torchrl's ``dump``/``load`` of a replay buffer, which also saves an empty one.

    torchrl's storage checkpointer refuses a storage that was never written to ("Cannot save a
    non-initialized storage"): the DQN replay buffer of a guided run with ``save_buffer=true``
    is still empty while behaviour cloning runs, so each of its checkpoints failed. An empty
    buffer is written as a marker file and restored by emptying the live buffer; a non-empty
    one is torchrl's own format (same adapter id, so older checkpoints still load).

    >>> import tempfile
    >>> from pathlib import Path
    >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
    >>> d = Path(tempfile.mkdtemp())
    >>> rb = ReplayBuffer(storage=LazyTensorStorage(4))
    >>> path = VerifiedCheckpoint(buffer=rb).save(d / "checkpoint-000000000001")
    >>> (path / "components" / "0000-buffer" / EmptyAwareReplayBufferAdapter.EMPTY).is_file()
    True
    """

    #: marker file of an empty buffer
    EMPTY = "sdqn_empty_buffer.json"

    def save(self, component: Any, path: Path, *, args, kwargs) -> Any:  # noqa: D102
        if len(component) == 0:
            path.mkdir(parents=True, exist_ok=True)
            atomic_write_json(path / self.EMPTY, {"len": 0})
            return None
        return super().save(component, path, args=args, kwargs=kwargs)

    def load(self, component: Any, path: Path, **kwargs: Any) -> Any:  # noqa: D102
        if (path / self.EMPTY).is_file():
            component.empty()
            return None
        return super().load(component, path, **kwargs)


class VerifiedCheckpoint(Checkpoint):
    """A :class:`~torchrl.checkpoint.Checkpoint` whose saves carry sizes and checksums.

    ``save(path)`` lets torchrl write the checkpoint under a hidden temporary name, records
    every file's size and SHA-256 in :data:`INTEGRITY_FILE` (atomically, last), fsyncs the
    tree and renames it to ``path``. A process killed at any point leaves either the previous
    checkpoint or the new complete one under ``path`` (plus a hidden temporary, removed on
    the next resume). Only the directory format is supported.
    """

    _saves = 0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.register_adapter(ReplayBuffer, EmptyAwareReplayBufferAdapter())

    def save(self, path: str | Path, **kwargs: Any) -> Path:  # noqa: D102 (see class)
        if kwargs.get("format", self.format) != "directory":
            raise ValueError("VerifiedCheckpoint supports format='directory' only")
        destination = self._local_path(path)
        partial = destination.parent / f".{destination.name}.partial-{uuid.uuid4().hex[:12]}"
        try:
            super().save(partial, **kwargs)
            VerifiedCheckpoint._saves += 1
            _maybe_fault(VerifiedCheckpoint._saves)
            files = tree_digest(partial)
            atomic_write_json(partial / INTEGRITY_FILE, {"version": 1, "files": files})
            fsync_tree(partial)
            self._publish_path(partial, destination)
            fsync_dir(destination.parent)
        finally:
            if partial.exists():
                shutil.rmtree(partial, ignore_errors=True)
        return destination


def _maybe_fault(count: int) -> None:
    target = os.environ.get(FAULT_ENV)
    if target and int(target) == count:
        os.kill(os.getpid(), signal.SIGKILL)


def verify_checkpoint(path: str | Path) -> list[str] | None:
    """Check a checkpoint against its integrity file without writing anything.

    Returns:
        ``[]`` when every recorded file has its recorded size and checksum, one line per
        problem otherwise, and ``None`` for a checkpoint written before integrity files
        existed (only torchrl's manifest and file inventory can be checked then: problems
        found there are still returned).
    """
    import json

    path = Path(path)
    try:
        manifest = Checkpoint.manifest(path)
    except Exception as err:
        return [f"manifest.json unreadable ({err})"]
    if path.is_file():  # a torchrl archive: zip CRCs guard it, no integrity file
        return None
    integrity = path / INTEGRITY_FILE
    if not integrity.is_file():
        missing = [
            f"{record['path']}/{rel}: missing"
            for record in manifest["components"].values()
            for rel in record["files"]
            if not (path / record["path"] / rel).is_file()
        ]
        return missing or None
    try:
        files = json.loads(integrity.read_text())["files"]
    except Exception as err:
        return [f"{INTEGRITY_FILE} unreadable ({err})"]
    return verify_tree(path, files)


def _rotated(directory: Path) -> list[tuple[int, Path]]:
    found = []
    for child in directory.iterdir():
        match = _ROTATED.match(child.name)
        if match:
            found.append((int(match.group(1)), child))
    return sorted(found)


def _restore_backups(directory: Path) -> None:
    # A save that replaces a checkpoint of the same step (the final save after the final
    # evaluation) moves the old one to ``.checkpoint-<step>.backup-*`` before renaming the new
    # one in: killed in between, the backup is the only copy of that step. Put it back if it
    # is complete (its bytes are not touched: a rename).
    for backup in sorted(directory.glob(".checkpoint-*.backup-*")):
        original = directory / backup.name[1:].split(".backup-")[0]
        if not original.exists() and not verify_checkpoint(backup):
            os.replace(backup, original)
            log.warning("restored %s from the backup of an interrupted save", original.name)


def _clean_partial_saves(directory: Path) -> None:
    _restore_backups(directory)
    # hidden temporaries of saves that were killed (ours and torchrl's staging folders)
    for child in directory.glob(".checkpoint-*"):
        if any(tag in child.name for tag in (".partial-", ".stage-", ".backup-", ".delete-")):
            shutil.rmtree(child, ignore_errors=True)


def resolve_resume(path: str | Path, quarantine: bool = False) -> Path:
    """The newest complete checkpoint of a run directory, its ``checkpoints/`` folder, or a path.

    A rotation folder's checkpoints are verified newest first (:func:`verify_checkpoint`); a
    damaged one is reported with a warning and skipped (moved aside to
    ``corrupt-checkpoint-<step>``, its bytes untouched, when ``quarantine``), so a run resumes
    from the last checkpoint that was written completely. With ``quarantine`` a complete
    checkpoint that an interrupted same-step save left only as its hidden backup is renamed
    back into place first. An explicitly named checkpoint that
    fails verification raises.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointMismatchError(f"resume={str(path)!r} does not exist")
    if (path / "checkpoints").is_dir():
        path = path / "checkpoints"
    if path.is_dir() and not (path / "manifest.json").exists():
        if quarantine:
            _restore_backups(path)
        rotated = _rotated(path)
        skipped = []
        for _step, candidate in reversed(rotated):
            problems = verify_checkpoint(candidate)
            if not problems:
                if problems is None:
                    log.warning(
                        "checkpoint %s has no %s (written by an older version): not verified",
                        candidate,
                        INTEGRITY_FILE,
                    )
                if skipped:
                    log.warning("resuming from %s, the newest complete checkpoint", candidate)
                return candidate
            message = f"checkpoint {str(candidate)!r} is damaged: {'; '.join(problems)}"
            if quarantine:
                aside = candidate.with_name(f"corrupt-{candidate.name}")
                os.replace(candidate, aside)
                message += f" (moved aside to {aside.name})"
            log.warning("%s; trying the previous checkpoint", message)
            skipped.append(message)
        if skipped:
            raise CheckpointMismatchError(
                f"no complete checkpoint under {str(path)!r}: {' | '.join(skipped)}"
            )
    elif path.is_dir():
        problems = verify_checkpoint(path)
        if problems:
            raise CheckpointMismatchError(
                f"checkpoint {str(path)!r} is damaged: {'; '.join(problems)}. Pass the run "
                f"directory instead to resume from the newest complete checkpoint."
            )
    if path.is_dir() and path.name == "checkpoints" and not _rotated(path):
        raise CheckpointMismatchError(
            f"no checkpoint under {str(path)!r} yet: the run stopped before its first checkpoint "
            f"(checkpoint_every_frames). Start it again without resume="
        )
    try:
        return resolve_checkpoint_path(path)
    except Exception as err:  # torchrl raises various errors on empty / foreign folders
        raise CheckpointMismatchError(
            f"no readable checkpoint under {str(path)!r}: {str(err).rstrip('.')}. Pass a run directory written "
            f"by sdqn-train, its checkpoints/ folder, or one checkpoint inside it."
        ) from err


class FinalStateRunCheckpointer(RunCheckpointer):
    """torchrl's :class:`~torchrl.checkpoint.RunCheckpointer`, whose final save is never lost.

    ``save(step, force=True)`` is skipped by torchrl when a checkpoint of that exact step was
    written already. A run's last rotated save and its end often fall on the same step, and the
    final evaluation comes between them: that row (and ``policy_best``'s record of it) was in
    ``eval.csv`` but not in any checkpoint, so a resume of the finished run (a requeued job, or
    one extended with a larger ``algo.total_frames``) lost it. Here a forced save at the same
    step rewrites that checkpoint when the run state changed since it was written (the
    wall-clock counter alone does not count).

    With ``log_dir``, each save also records in ``run_state`` the number of lines of every
    csv file below it (torchrl's ``CSVLogger`` appends one line per scalar and flushes), and
    ``restore`` cuts each file back to that length: scalars logged after the checkpoint are
    logged again by the resumed run, not twice.

    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> d = Path(tempfile.mkdtemp())
    >>> state = {"frames": 8, "eval_rows": []}
    >>> run = FinalStateRunCheckpointer(
    ...     VerifiedCheckpoint(run_state=state), directory=d, interval=8
    ... )
    >>> run.save(8) is not None  # the scheduled save
    True
    >>> state["eval_rows"].append({"frames": 8})  # the final evaluation
    >>> run.save(8, force=True) is not None  # torchrl's own would skip this one
    True
    """

    _IGNORED = ("wall_clock",)
    #: ``run_state`` key: lines of each csv logger file (under ``log_dir``) at save time
    LOG_LINES = "log_lines"

    def __init__(self, *args: Any, log_dir: str | Path | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._saved_state: str | None = None

    def _state(self) -> dict | None:
        state = self.checkpoint.components.get("run_state")
        return state if isinstance(state, dict) else None

    def _record_log_lines(self) -> None:
        # torchrl's csv logger appends (and flushes) one line per scalar: a resume cuts each
        # file back to its length at the checkpoint, so nothing is logged twice
        state = self._state()
        if state is None or self.log_dir is None or not self.log_dir.is_dir():
            return
        state[self.LOG_LINES] = {
            str(f.relative_to(self.log_dir)): f.read_bytes().count(b"\n")
            for f in sorted(self.log_dir.rglob("*.csv"))
        }

    def start_logs_afresh(self) -> None:
        """Empty the csv logger's files under ``log_dir``: for a run that starts from zero
        where one was killed before its first checkpoint (it would append to them)."""
        self._trim_logs(lines={})

    def _trim_logs(self, lines: dict | None = None) -> None:
        from sdqn_torchrl._io import atomic_write_bytes

        if lines is None:
            state = self._state()
            lines = None if state is None else state.get(self.LOG_LINES)
        if lines is None or self.log_dir is None or not self.log_dir.is_dir():
            return
        for f in sorted(self.log_dir.rglob("*.csv")):
            keep = int(lines.get(str(f.relative_to(self.log_dir)), 0))
            data = f.read_bytes()
            if data.count(b"\n") > keep:
                kept = b"".join(data.splitlines(keepends=True)[:keep])
                atomic_write_bytes(f, kept)

    def _fingerprint(self) -> str | None:
        import json

        state = self._state()
        if state is None:
            return None
        kept = {k: v for k, v in state.items() if k not in self._IGNORED}
        return json.dumps(kept, sort_keys=True, default=str)

    def restore(self, *, map_location: Any = None) -> bool:  # noqa: D102
        restored = super().restore(map_location=map_location)
        if restored:
            self._trim_logs()
            self._saved_state = self._fingerprint()
        return restored

    def save(self, step: int, *, force: bool = False) -> Path | None:  # noqa: D102
        if self.rotation is None:
            return None
        if not force and step - self._last_step < self.interval:
            return None
        self._record_log_lines()
        if force and step == self._last_step and self._fingerprint() == self._saved_state:
            return None  # nothing happened since this step's checkpoint
        last, self._last_step = self._last_step, -(10**18)  # torchrl's check lets it through
        try:
            path = super().save(step, force=True)
        except BaseException:
            self._last_step = last
            raise
        self._saved_state = self._fingerprint()
        return path
