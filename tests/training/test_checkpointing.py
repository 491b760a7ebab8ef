"""Checkpoint integrity: sizes and checksums at save, read-only verification, fallback."""

from __future__ import annotations

import logging

import pytest
import torch
from torchrl.checkpoint import RunCheckpointer

from sdqn_torchrl._io import file_sha256
from sdqn_torchrl.training.checkpointing import (
    INTEGRITY_FILE,
    CheckpointMismatchError,
    VerifiedCheckpoint,
    resolve_resume,
    verify_checkpoint,
)


def _two_checkpoints(tmp_path):
    net = torch.nn.Linear(64, 32)
    state = {"step": 0}
    ckpt = VerifiedCheckpoint(model=net, run_state=state)
    run = RunCheckpointer(ckpt, directory=tmp_path / "checkpoints", interval=1, keep_last=3)
    run.save(1)
    with torch.no_grad():
        net.weight.add_(1.0)
    state["step"] = 2
    run.save(2)
    paths = sorted((tmp_path / "checkpoints").iterdir())
    return net, paths


def _largest_file(path):
    return max((p for p in path.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def test_save_records_every_file_and_verifies(tmp_path):
    _, (first, second) = _two_checkpoints(tmp_path)
    assert verify_checkpoint(first) == [] and verify_checkpoint(second) == []
    assert (second / INTEGRITY_FILE).is_file()
    assert not [p for p in (tmp_path / "checkpoints").iterdir() if p.name.startswith(".")]


def test_truncated_checkpoint_is_detected_and_skipped_without_touching_it(tmp_path, caplog):
    _, (first, second) = _two_checkpoints(tmp_path)
    victim = _largest_file(second / "components")
    victim.write_bytes(victim.read_bytes()[:100])  # a torn write
    digest, size = file_sha256(victim), victim.stat().st_size
    problems = verify_checkpoint(second)
    assert problems and "truncated" in problems[0]
    with caplog.at_level(logging.WARNING):
        chosen = resolve_resume(tmp_path)
    assert chosen == first
    assert "damaged" in caplog.text and victim.name in caplog.text
    # read-only: the damaged file keeps its bytes (torchrl's loader would re-extend it)
    assert victim.stat().st_size == size and file_sha256(victim) == digest
    # naming the damaged checkpoint itself is an error, not a silent load
    with pytest.raises(CheckpointMismatchError, match="damaged.*Pass the run directory"):
        resolve_resume(second)


def test_flipped_byte_is_a_checksum_mismatch(tmp_path):
    _, (_, second) = _two_checkpoints(tmp_path)
    victim = _largest_file(second / "components")
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    assert any("checksum" in p for p in verify_checkpoint(second))


def test_quarantine_moves_aside_and_the_previous_checkpoint_loads(tmp_path):
    net, (first, second) = _two_checkpoints(tmp_path)
    (second / "manifest.json").write_text("{")
    assert resolve_resume(tmp_path, quarantine=True) == first
    assert not second.exists() and (second.parent / f"corrupt-{second.name}").is_dir()
    mtimes = {p: p.stat().st_mtime_ns for p in first.rglob("*") if p.is_file()}
    restored = torch.nn.Linear(64, 32)
    VerifiedCheckpoint(model=restored).load(first, components={"model"})
    torch.testing.assert_close(restored.weight + 1.0, net.weight)
    # loading reads only: same bytes, same modification times
    assert verify_checkpoint(first) == []
    assert mtimes == {p: p.stat().st_mtime_ns for p in first.rglob("*") if p.is_file()}


def test_every_checkpoint_damaged_is_an_error(tmp_path):
    _, paths = _two_checkpoints(tmp_path)
    for path in paths:
        (path / INTEGRITY_FILE).write_text("not json")
    with pytest.raises(CheckpointMismatchError, match="no complete checkpoint"):
        resolve_resume(tmp_path)


def test_legacy_checkpoint_without_integrity_file_still_resumes(tmp_path, caplog):
    _, (_, second) = _two_checkpoints(tmp_path)
    (second / INTEGRITY_FILE).unlink()
    assert verify_checkpoint(second) is None
    with caplog.at_level(logging.WARNING):
        assert resolve_resume(tmp_path) == second
    assert "not verified" in caplog.text


def test_a_fresh_start_in_a_killed_runs_directory_removes_its_temporaries(tmp_path):
    from omegaconf import OmegaConf

    from sdqn_torchrl.training.resume import start_run_checkpointer

    stale = tmp_path / "checkpoints" / ".checkpoint-000000000128.partial-0123456789ab"
    stale.mkdir(parents=True)
    cfg = OmegaConf.create({"resume": None, "checkpoint_every_frames": 10})
    start_run_checkpointer(VerifiedCheckpoint(model=torch.nn.Linear(2, 1)), cfg, tmp_path, {})
    assert not stale.exists()
    # resuming that directory before any checkpoint exists says what to do
    with pytest.raises(CheckpointMismatchError, match="before its first checkpoint"):
        resolve_resume(tmp_path)


def _buffer(prioritized: bool):
    from torchrl.data import (
        LazyTensorStorage,
        TensorDictPrioritizedReplayBuffer,
        TensorDictReplayBuffer,
    )

    storage = LazyTensorStorage(32)
    if prioritized:
        return TensorDictPrioritizedReplayBuffer(
            alpha=0.6, beta=0.4, storage=storage, batch_size=4, priority_key="td_error"
        )
    return TensorDictReplayBuffer(storage=storage, batch_size=4)


@pytest.mark.parametrize("prioritized", [False, True])
def test_an_empty_replay_buffer_is_saved_and_restored_empty(tmp_path, prioritized):
    """An empty buffer (e.g. the DQN buffer while behaviour cloning runs) checkpoints."""
    from tensordict import TensorDict

    def data(n):
        extra = {"td_error": torch.ones(n)} if prioritized else {}
        return TensorDict({"x": torch.arange(float(n)), **extra}, [n])

    empty, full = _buffer(prioritized), _buffer(prioritized)
    full.extend(data(8))
    path = VerifiedCheckpoint(empty=empty, full=full).save(tmp_path / "checkpoint-000000000001")
    assert verify_checkpoint(path) == []
    # loading into buffers that hold other data: the empty one comes back empty
    empty2, full2 = _buffer(prioritized), _buffer(prioritized)
    empty2.extend(data(3))
    VerifiedCheckpoint(empty=empty2, full=full2).load(path)
    assert len(empty2) == 0
    assert len(full2) == 8 and torch.equal(full2[:]["x"].sort().values, torch.arange(8.0))


def test_a_save_killed_while_replacing_a_checkpoint_of_the_same_step_keeps_the_old_one(tmp_path):
    """torchrl moves the old checkpoint of that step to a hidden backup, then renames the new
    one in; killed in between, resume renames the backup back (bytes untouched)."""
    _, (first, second) = _two_checkpoints(tmp_path)
    digest = file_sha256(_largest_file(second))
    backup = second.with_name(f".{second.name}.backup-0123456789abcdef")
    second.rename(backup)
    # read-only resolution does not move anything (and sees only the older checkpoint)
    assert resolve_resume(tmp_path) == first and backup.exists()
    assert resolve_resume(tmp_path, quarantine=True) == second
    assert not backup.exists() and verify_checkpoint(second) == []
    assert file_sha256(_largest_file(second)) == digest
