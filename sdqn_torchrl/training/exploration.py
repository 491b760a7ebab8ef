"""Epsilon-greedy exploration whose annealing step costs O(1) tensor ops per batch, and the
module that hands an explored action to a preference-ordered shield."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.modules import EGreedyModule

__all__ = ["BatchedEGreedyModule", "ChosenActionFirst"]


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


class ChosenActionFirst(TensorDictModuleBase):
    """Puts each agent's chosen action at the top of its action values, the order kept below.

    A PIBT shield (``SafetyFilter(fallback="pibt")``) takes the policy's action values as each
    agent's preference order, not the action entry. After epsilon-greedy exploration this
    module makes the explored action the agent's first preference, so the shield executes
    exploration too; the other actions keep the network's order behind it. Greedy actions are
    already on top, so those values are unchanged.

    Args:
        action_key: the chosen action (int64 ``[*B, A]``).
        action_value_key: the values it reorders (``[*B, A, K]``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict(
        ...     {("agents", "action"): torch.tensor([[2]]),
        ...      ("agents", "action_value"): torch.tensor([[[0.5, 0.1, -1.0]]])},
        ...     batch_size=[1],
        ... )
        >>> ChosenActionFirst()(td)["agents", "action_value"].argmax(-1)
        tensor([[2]])
    """

    def __init__(
        self,
        action_key: NestedKey = ("agents", "action"),
        action_value_key: NestedKey = ("agents", "action_value"),
    ) -> None:
        super().__init__()
        self.action_key = unravel_key(action_key)
        self.action_value_key = unravel_key(action_value_key)
        self.in_keys = [self.action_key, self.action_value_key]
        self.out_keys = [self.action_value_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = tensordict.get(self.action_value_key)
        action = tensordict.get(self.action_key)
        top = values.max(-1, keepdim=True).values + 1.0
        chosen = torch.nn.functional.one_hot(action, values.shape[-1]).bool()
        tensordict.set(self.action_value_key, torch.where(chosen, top, values))
        return tensordict
