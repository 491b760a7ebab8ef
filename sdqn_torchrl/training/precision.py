"""The ``precision`` switch of a training run: fp32, or bf16 autocast where the hardware has it.

``precision: auto | fp32 | bf16`` (top-level key of :class:`~sdqn_torchrl.config.TrainConfig`)
selects the compute dtype of the ANN's forward passes in :func:`~sdqn_torchrl.training.train_dqn`:
collection, the DQN / behaviour-cloning updates and the in-training evaluation. Only the
convolutions run in bf16 (``torch.autocast``); master weights, Adam's state, the networks'
outputs (Q-values), TD targets, priorities and the loss reduction stay fp32, because the
Q-network casts its output back to fp32 (:meth:`~sdqn_torchrl.modules.PaperQNet.set_precision`).
The SNN conversion, conversion rates, dataset labels and the export never use this switch: they
are fidelity measurements and run in fp32.

``auto`` resolves to ``bf16`` where bf16 matmuls/convolutions are native: on CUDA, and on a CPU
with AMX (``amx_bf16``) or AVX-512-BF16 (``avx512_bf16``). The CPU flags are read from
``/proc/cpuinfo`` (Linux); elsewhere torch's own CPU probes (``torch.cpu._is_amx_tile_supported``,
``torch.cpu._is_avx512_bf16_supported``) decide. On a CPU without them bf16 is emulated and
slower than fp32, so ``auto`` keeps fp32 there (an explicit ``precision=bf16`` is still honoured).
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

__all__ = ["PRECISIONS", "cpu_has_fast_bf16", "resolve_precision", "precision_dtype"]

PRECISIONS = ("auto", "fp32", "bf16")

_BF16_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})


def _cpuinfo_flags(path: str | Path = "/proc/cpuinfo") -> frozenset[str] | None:
    """The ``flags`` of the first CPU in ``/proc/cpuinfo``; ``None`` where the file is absent."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return None


@functools.cache
def cpu_has_fast_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AMX or AVX-512-BF16).

    Examples:
        >>> isinstance(cpu_has_fast_bf16(), bool)
        True
    """
    flags = _cpuinfo_flags()
    if flags is not None:
        return bool(flags & _BF16_FLAGS)
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """``"fp32"`` or ``"bf16"``: what ``precision`` means on ``device``.

    Args:
        precision: ``"auto"``, ``"fp32"`` or ``"bf16"``.
        device: the device the networks run on.

    Raises:
        ValueError: for any other ``precision``.

    Examples:
        >>> resolve_precision("fp32")
        'fp32'
        >>> resolve_precision("auto", "cpu") in ("fp32", "bf16")
        True
    """
    if precision not in PRECISIONS:
        raise ValueError(
            f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r} "
            f"(auto: bf16 on CUDA or on a CPU with AMX / AVX-512-BF16, else fp32)"
        )
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if device.type == "cpu":
        return "bf16" if cpu_has_fast_bf16() else "fp32"
    return "fp32"


def precision_dtype(precision: str) -> torch.dtype:
    """The compute dtype of a resolved precision (``"fp32"`` or ``"bf16"``)."""
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp32":
        return torch.float32
    raise ValueError(f"expected a resolved precision 'fp32' or 'bf16', got {precision!r}")
