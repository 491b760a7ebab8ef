"""A collection policy that runs under ``torch.inference_mode``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential

__all__ = ["InferencePolicy"]


class InferencePolicy(TensorDictSequential):
    """``TensorDictSequential`` whose forward runs in ``torch.inference_mode()``.

    TorchRL's collectors already disable autograd (``torch.no_grad``); inference mode also skips
    the version-counter and view bookkeeping of every tensor the policy creates, which is
    measurable when the policy's forward is a few milliseconds per env step
    (``benchmarks/bench_training.py``). The tensors it writes (actions, action values) are
    inference tensors: they can be read, copied and stored anywhere, but not modified in place
    or saved for a backward pass, which a collection policy's outputs never are. Modules that
    keep state across calls (``EGreedyModule``'s epsilon) are updated outside the forward.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> policy = InferencePolicy(TensorDictModule(torch.nn.Linear(3, 2), ["x"], ["y"]))
        >>> td = policy(TensorDict(x=torch.zeros(4, 3), batch_size=[4]))
        >>> td["y"].is_inference(), td["y"].requires_grad
        (True, False)
    """

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        with torch.inference_mode():
            return super().forward(tensordict, *args, **kwargs)
