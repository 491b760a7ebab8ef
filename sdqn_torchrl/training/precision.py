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
with AMX (``amx_bf16``) or AVX-512-BF16 (``avx512_bf16``) whose oneDNN build runs the grid nets'
bf16 convolutions (:func:`~sdqn_torchrl.modules.low_precision.bf16_conv_supported`). The CPU
flags are read from ``/proc/cpuinfo`` (Linux); elsewhere torch's own CPU probes
(``torch.cpu._is_amx_tile_supported``, ``torch.cpu._is_avx512_bf16_supported``) decide. On a CPU
with only emulated bf16, fp32 is faster, so ``auto`` keeps fp32 there and says so once in the
log. An explicit ``precision=bf16`` is honoured where the bf16 convolutions run at all; on a CPU
without them (an AVX2-only CPU: oneDNN needs ``avx_ne_convert`` or AVX-512 BW/VL/DQ) it is
refused with one line naming the missing features and the fix, when the config is resolved,
before any worker process starts. The networks carry the resolved precision, so collector
workers inherit it.
"""

from __future__ import annotations

import functools
import logging

import torch

from sdqn_torchrl.modules.low_precision import (
    _cpu_flags,
    bf16_conv_supported,
    bf16_unsupported_reason,
)

__all__ = [
    "PRECISIONS",
    "check_precision_config",
    "cpu_has_fast_bf16",
    "resolve_precision",
    "precision_dtype",
]

PRECISIONS = ("auto", "fp32", "bf16")

_BF16_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})

log = logging.getLogger(__name__)


@functools.cache
def _log_auto_fp32(reason: str) -> None:
    # functools.cache: said once per process
    log.info("precision=auto -> fp32 (%s)", reason)


@functools.cache
def cpu_has_fast_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AMX or AVX-512-BF16).

    Examples:
        >>> isinstance(cpu_has_fast_bf16(), bool)
        True
    """
    flags = _cpu_flags()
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
        ValueError: for any other ``precision``, or ``"bf16"`` on a CPU without bf16
            convolutions (the message names the missing features and the fix).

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
    device = torch.device(device)
    if precision == "fp32":
        return precision
    if precision == "bf16":
        if device.type == "cpu" and not bf16_conv_supported():
            raise ValueError(bf16_unsupported_reason())
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if device.type == "cpu":
        if not cpu_has_fast_bf16():
            _log_auto_fp32("this CPU has no AMX / AVX-512-BF16: bf16 would be emulated")
            return "fp32"
        if not bf16_conv_supported():
            _log_auto_fp32("this CPU's oneDNN build has no bf16 convolution")
            return "fp32"
        return "bf16"
    return "fp32"


def check_precision_config(cfg, device: str | torch.device | None = None) -> dict[str, str]:
    """Resolve every precision key of a run's config up front; a clear error if one cannot run.

    Reads the top-level ``precision`` (training) and ``distill.precision`` where present, so a
    ``precision=bf16`` that this CPU cannot run fails when the run starts, in the main process,
    not in a collector worker or after training.

    Args:
        cfg: the run's config (Hydra ``DictConfig`` or a dataclass config).
        device: default ``cfg.device`` (``"cpu"`` if absent).

    Returns:
        ``{"precision": ..., "distill.precision": ...}``: the resolved values of the keys present.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> check_precision_config(TrainConfig())["precision"] in ("fp32", "bf16")
        True
    """
    device = device if device is not None else (getattr(cfg, "device", None) or "cpu")
    resolved = {}
    if getattr(cfg, "precision", None) is not None:
        resolved["precision"] = resolve_precision(cfg.precision, device)
    distill_cfg = getattr(cfg, "distill", None)
    if distill_cfg is not None and getattr(distill_cfg, "precision", None) is not None:
        resolved["distill.precision"] = resolve_precision(distill_cfg.precision, device)
    return resolved


def precision_dtype(precision: str) -> torch.dtype:
    """The compute dtype of a resolved precision (``"fp32"`` or ``"bf16"``)."""
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp32":
        return torch.float32
    raise ValueError(f"expected a resolved precision 'fp32' or 'bf16', got {precision!r}")
