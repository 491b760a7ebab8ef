"""The ``allocator`` switch of a training run: keep freed tensor memory in the process.

``allocator: auto | system`` (top-level key of :class:`~sdqn_torchrl.config.TrainConfig`).
A DQN update on the CPU allocates and frees the same few megabytes of activations, saved
tensors and gradients every step. With glibc's default settings those blocks (``>= 128 KiB``)
go back to the kernel when freed (``munmap``, or a trim of the heap top) and every new one is
faulted in again page by page: ~1,200 minor page faults and 1-2 ms of system time per update of
the paper network at batch 64, ~15% of the bf16 update (``benchmarks/bench_training.py``).
``auto`` raises glibc's mmap and trim thresholds (``mallopt``) so that such blocks are served
from, and returned to, the process's own heap: no page faults in the steady state, at the cost
of keeping up to :data:`TRIM_THRESHOLD` bytes of freed memory resident. The same remedy as
PyTorch's CPU tuning guide's jemalloc/tcmalloc advice, without a preloaded library. Where the C
library is not glibc (macOS, Windows, musl) ``auto`` does nothing; ``system`` never touches it.
Numerics are unaffected: only where the bytes live changes.
"""

from __future__ import annotations

import ctypes
import functools
import platform
import sys

__all__ = ["ALLOCATORS", "MMAP_THRESHOLD", "TRIM_THRESHOLD", "configure_allocator"]

ALLOCATORS = ("auto", "system")

#: blocks up to this size come from the heap instead of their own mmap (glibc's maximum)
MMAP_THRESHOLD = 32 << 20
#: freed memory at the heap's top is returned to the kernel only beyond this
TRIM_THRESHOLD = 256 << 20

# mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # pragma: no cover - glibc without the usual soname
        return None


def configure_allocator(allocator: str = "auto") -> bool:
    """Apply ``allocator`` to this process; return whether malloc's settings were changed.

    Call it once per process (the learner, each collector worker); calling it again is harmless.

    Args:
        allocator: ``"auto"`` (glibc: keep freed blocks in the process) or ``"system"``.

    Raises:
        ValueError: for any other value.

    Examples:
        >>> configure_allocator("system")
        False
        >>> configure_allocator("auto") in (True, False)  # False where libc is not glibc
        True
    """
    if allocator not in ALLOCATORS:
        raise ValueError(
            f"allocator must be one of {', '.join(ALLOCATORS)}, got {allocator!r} "
            "(auto: keep freed tensor memory in the process where libc is glibc; system: "
            "leave malloc's defaults)"
        )
    libc = _glibc() if allocator == "auto" else None
    if libc is None:
        return False
    # mallopt returns 1 on success; the mmap threshold first (it also fixes the dynamic one)
    ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    return libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and ok
