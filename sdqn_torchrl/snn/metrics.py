"""How well a spiking network keeps its ANN's decisions: the paper's conversion rate (CR), ties.

One rule for every CR in the package (:func:`decision_agreement`): the candidate agrees when its
best value is **unique** and sits at the reference's greedy action. :func:`conversion_rate` and
:func:`conversion_stats` apply it to two networks on states, or to outputs computed elsewhere
(e.g. a chip-discretised network's spike counts).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from sdqn_torchrl.snn.network import SpikingQNet

__all__ = ["conversion_rate", "conversion_stats", "decision_agreement", "tied_fraction"]


def _tied(q_values: torch.Tensor) -> torch.Tensor:
    """Per decision: is the best value shared by two or more actions?"""
    return (q_values == q_values.max(-1, keepdim=True).values).sum(-1) > 1


def decision_agreement(
    reference: torch.Tensor, candidate: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-decision ``(agree, tied, silent)`` masks of a candidate against a reference.

    The rule of every conversion rate in the package: the candidate agrees when its best value
    is **unique** and sits at the reference's greedy action. A tie at the top, all-zero outputs
    (a "silent" SNN, no output spike) included, is a disagreement: ``argmax`` would pick the
    lowest tied index, and a CR counting that would measure how often the reference's best
    action happens to be action 0. The reference's action is its ``argmax`` (the distillation
    label). Integer inputs are actions (never tied).

    Args:
        reference: Q-values ``[..., A]`` or actions ``[...]``.
        candidate: Q-values ``[..., A]`` or actions ``[...]``, same leading shape.

    Examples:
        >>> import torch
        >>> ref = torch.tensor([[0.1, 0.9], [0.8, 0.2], [0.8, 0.2]])
        >>> agree, tied, silent = decision_agreement(ref, torch.tensor([[0., 2.], [0., 0.], [1., 1.]]))
        >>> agree.tolist(), tied.tolist(), silent.tolist()
        ([True, False, False], [False, True, True], [False, True, False])
    """
    ref = reference.argmax(-1) if torch.is_floating_point(reference) else reference
    if torch.is_floating_point(candidate):
        tied = _tied(candidate)
        silent = (candidate == 0).all(-1)
        cand = candidate.argmax(-1)
    else:
        cand = candidate
        tied = silent = torch.zeros(cand.shape, dtype=torch.bool, device=cand.device)
    if ref.shape != cand.shape:
        raise ValueError(
            f"reference and candidate decide over different shapes: {tuple(ref.shape)} vs "
            f"{tuple(cand.shape)}; pass Q-values [..., A] or actions [...] for the same states."
        )
    return (ref.to(cand.device) == cand) & ~tied, tied, silent


def tied_fraction(q_values: torch.Tensor) -> float:
    """Fraction of decisions whose best Q-value is shared by two or more actions.

    Spike-count Q-values tie often (all zero when nothing reaches the output); ``argmax`` then picks
    the lowest action index, so a CR measured on spike counts means little unless this is small.
    Report it next to the CR.

    Examples:
        >>> import torch
        >>> tied_fraction(torch.tensor([[0.0, 0.0, 0.0], [1.0, 3.0, 2.0]]))
        0.5
    """
    if q_values.numel() == 0:
        raise ValueError("tied_fraction needs at least one decision.")
    return float(_tied(q_values).float().mean())


def _network_outputs(
    reference: nn.Module,
    candidate: nn.Module,
    states: torch.Tensor | TensorDictBase,
    batch_size: int,
    key: NestedKey,
):
    """Both networks' outputs on the same states, chunk by chunk, on the reference's device."""
    if isinstance(states, TensorDictBase):
        states = states.get(key)
    if not isinstance(states, torch.Tensor):
        raise TypeError(f"states must be a tensor or a tensordict, got {type(states).__name__}")
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    nd = next((m._event_ndim for m in (candidate, reference) if isinstance(m, SpikingQNet)), 3)
    if states.dim() < nd:
        raise ValueError(f"states must be [..., C, H, W], got shape {tuple(states.shape)}")
    flat = states.reshape(-1, *states.shape[states.dim() - nd :])
    if flat.shape[0] == 0:
        raise ValueError("conversion_rate needs at least one state.")
    device = next((p.device for p in reference.parameters()), flat.device)
    with torch.no_grad():
        for chunk in flat.split(int(batch_size)):
            dtype = chunk.dtype if chunk.is_floating_point() else torch.get_default_dtype()
            chunk = chunk.to(device, dtype)  # binary planes may be stored as bool / uint8
            yield reference(chunk), candidate(chunk)


def conversion_stats(
    reference: nn.Module | torch.Tensor,
    candidate: nn.Module | torch.Tensor,
    states: torch.Tensor | TensorDictBase | None = None,
    batch_size: int = 1024,
    *,
    key: NestedKey = "observation",
) -> dict[str, float]:
    """The paper's CR with the fractions that qualify it.

    Returns ``cr``, ``tied_fraction`` (the candidate's top output shared by two or more actions,
    silent ones included), ``silent_fraction`` (all outputs zero) and ``states`` (the number of
    decisions). Ties are misses (:func:`decision_agreement`). Arguments as in
    :func:`conversion_rate`.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(5, 5, bias=False)
        >>> stats = conversion_stats(ann, ann, torch.rand(8, 5, 16, 16) < 0.05)
        >>> stats["cr"], stats["tied_fraction"]
        (1.0, 0.0)
    """
    if states is None:
        if isinstance(reference, nn.Module) or isinstance(candidate, nn.Module):
            raise TypeError(
                "conversion_rate of two networks needs the states to run them on: "
                "conversion_rate(ann, snn, states); without states, pass their outputs."
            )
        if reference.numel() == 0 or candidate.numel() == 0:
            raise ValueError("conversion_rate needs at least one decision.")
        pairs = [(reference, candidate)]
    elif isinstance(reference, nn.Module) and isinstance(candidate, nn.Module):
        pairs = _network_outputs(reference, candidate, states, batch_size, key)
    else:
        raise TypeError(
            f"With states, reference and candidate must be networks (nn.Module), got "
            f"{type(reference).__name__} and {type(candidate).__name__}; to compare outputs "
            "computed elsewhere, call conversion_rate(reference_q, candidate_q) without states."
        )
    agree = tied = silent = n = 0
    for ref, cand in pairs:
        a, t, z = decision_agreement(ref, cand)
        agree, tied, silent = agree + int(a.sum()), tied + int(t.sum()), silent + int(z.sum())
        n += a.numel()
    return {"cr": agree / n, "tied_fraction": tied / n, "silent_fraction": silent / n, "states": n}


def conversion_rate(
    reference: nn.Module | torch.Tensor,
    candidate: nn.Module | torch.Tensor,
    states: torch.Tensor | TensorDictBase | None = None,
    batch_size: int = 1024,
    *,
    key: NestedKey = "observation",
) -> float:
    """The paper's CR: fraction of decisions where the candidate's greedy action equals the
    reference's.

    Two ways to call it. With ``states``, ``reference`` and ``candidate`` are networks (the ANN
    and its SNN) and both see the same states (``[..., C, H, W]``, any leading dims, bool or
    float) in batches of ``batch_size``, on the reference's device. Without, they are outputs
    computed elsewhere: Q-values ``[..., A]`` or actions ``[...]`` (integer dtype) for the same
    decisions. A tie at the top of the candidate's outputs (including all-zero outputs) counts as
    a miss (:func:`decision_agreement`); report :func:`conversion_stats`' ``tied_fraction`` next
    to it.

    Args:
        reference: the ANN (any ``[..., C, H, W] -> [..., A]`` module), or its outputs.
        candidate: the SNN (a :class:`~sdqn_torchrl.snn.SpikingQNet`, or another network), or its
            outputs.
        states: a tensor of states, or a tensordict holding them under ``key``; ``None`` when
            ``reference`` and ``candidate`` are outputs.
        batch_size: states per forward pass.
        key: the observation entry when ``states`` is a tensordict.

    Returns:
        Agreement in [0, 1].

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> ann = PaperQNet(5, 5, bias=False)
        >>> conversion_rate(ann, ann, torch.rand(64, 5, 16, 16) < 0.05)
        1.0
        >>> conversion_rate(torch.tensor([[0.1, 0.9], [0.8, 0.2]]), torch.tensor([1, 1]))
        0.5
        >>> conversion_rate(torch.tensor([[0.8, 0.2]]), torch.tensor([[0.0, 0.0]]))  # silent
        0.0
    """
    return conversion_stats(reference, candidate, states, batch_size, key=key)["cr"]
