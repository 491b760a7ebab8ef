"""The allocator switch: bad values refused, and ``auto`` ends the per-step page faults."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sdqn_torchrl.training.allocator import _glibc, configure_allocator

# a 16 MiB tensor: by default glibc maps it on its own (freed: unmapped, faulted in again next
# time); with auto it comes from the heap and stays. Prints: changed?, mmapped bytes it added,
# minor page faults of 20 more allocate/free rounds of sixteen 1 MiB tensors (an update's pattern)
_PROBE = """
import ctypes, resource, sys, torch
from sdqn_torchrl.training.allocator import configure_allocator
class Info(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
print(configure_allocator(sys.argv[1]))
mapped = libc.mallinfo2().hblkhd
big = torch.ones(4 << 20)
print(libc.mallinfo2().hblkhd - mapped)
del big
def step():
    return [torch.ones(1 << 18) for _ in range(16)]
for _ in range(5):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _probe(allocator: str) -> tuple[str, int, int]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, allocator], capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0], int(out[1]), int(out[2])


def test_unknown_allocator_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="allocator must be one of auto, system"):
        configure_allocator("jemalloc")


def test_system_leaves_malloc_alone():
    assert configure_allocator("system") is False


@pytest.mark.skipif(_glibc() is None, reason="mallopt thresholds are glibc's")
def test_auto_keeps_freed_blocks_in_the_process():
    changed, mapped, faults = _probe("auto")
    unchanged, system_mapped, _ = _probe("system")
    assert (changed, unchanged) == ("True", "False")
    assert system_mapped >= 16 << 20 and mapped == 0
    # 20 rounds x 16 MiB = 81,920 pages; glibc's default returns them to the kernel in some
    # heap states (then every round faults them in again), auto never does
    assert faults < 100


def test_train_dqn_refuses_an_unknown_allocator(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny()
    cfg.allocator = "tcmalloc"
    with pytest.raises(ValueError, match="allocator must be one of"):
        train_dqn(cfg, tmp_path)
