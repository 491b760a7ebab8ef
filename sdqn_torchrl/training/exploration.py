"""Epsilon-greedy exploration whose annealing step costs O(1) tensor ops per batch."""

from __future__ import annotations

import numpy as np
import torch
from torchrl.modules import EGreedyModule

__all__ = ["BatchedEGreedyModule"]


class BatchedEGreedyModule(EGreedyModule):
    """torchrl's :class:`~torchrl.modules.EGreedyModule` with a cheap :meth:`step`.

    torchrl's ``step(frames)`` runs ``frames`` iterations of four tensor ops on the 0-dim
    ``eps`` buffer: ~1.4 ms of the learner's CPU per 128-frame batch
    (``benchmarks/bench_training.py``), paid on every batch of a training run. This subclass
    runs the same recurrence ``eps = max(eps_end, eps - (eps_init - eps_end) / N)`` on NumPy
    float32 scalars (one IEEE rounding per subtraction, as torch's fp32 kernel does) and writes
    the buffer once, so the schedule is bit-identical (``tests/training/test_exploration.py``);
    once ``eps`` reached ``eps_end`` the loop stops early. Same buffers and state dict, so
    checkpoints load into either class; the forward is torchrl's.

    Examples:
        >>> from torchrl.data import Categorical
        >>> explore = BatchedEGreedyModule(
        ...     Categorical(4), eps_init=1.0, eps_end=0.1, annealing_num_steps=100
        ... )
        >>> explore.step(50)
        >>> round(float(explore.eps), 4)
        0.55
        >>> explore.step(1000)
        >>> float(explore.eps) == float(explore.eps_end)
        True
    """

    def step(self, frames: int = 1) -> None:
        """Anneal epsilon by ``frames`` frames (see the class docstring)."""
        if frames <= 0:
            return
        # the decrement exactly as torchrl computes it (fp32 tensor ops), then fp32 scalars
        delta = np.float32(((self.eps_init - self.eps_end) / self.annealing_num_steps).item())
        end = np.float32(self.eps_end.item())
        eps = np.float32(self.eps.item())
        if delta == 0:  # constant epsilon
            frames = 1
        for _ in range(int(frames)):
            new = np.float32(eps - delta)
            if new <= end:  # torch.maximum(eps_end, ...): stays at eps_end from here on
                eps = end
                break
            eps = new
        with torch.no_grad():
            self.eps.fill_(float(eps))
