"""Set-valued imitation losses of planner-guided training, as torchrl ``LossModule``s.

A fleet planner breaks ties at random, so what it labels is a *set* of equally good moves
(``("agents", "expert_moves")``, written by :class:`~sdqn_torchrl.training.guided.ExpertLabeller`);
the losses accept any move of that set. Both read their keys from ``tensor_keys`` (torchrl's
``set_keys``), so they work on flat per-AGV samples or any other layout.

* :class:`SetImitationLoss`: ``-log sum_{a in S} softmax(Q)(a)`` (behaviour cloning towards S).
* :class:`SetMarginLoss`: DQfD's large-margin loss ``max_a [Q(a) + l(a)] - max_{a in S} Q(a)``
  (:func:`margin_loss` on tensors).
* :func:`behaviour_cloning_step`: one optimiser step of :class:`SetImitationLoss`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from sdqn_torchrl._moves import STAY

__all__ = ["SetImitationLoss", "SetMarginLoss", "margin_loss", "behaviour_cloning_step"]


def _target_set(
    num_actions: int, expert_action: torch.Tensor | None, expert_moves: torch.Tensor | None
) -> torch.Tensor:
    """bool ``[N, num_actions]`` accepted set (the expert's action when no set is given)."""
    if expert_moves is not None:
        return expert_moves[..., :num_actions]
    return torch.zeros(
        (*expert_action.shape, num_actions), dtype=torch.bool, device=expert_action.device
    ).scatter(
        -1,
        expert_action.clamp(max=num_actions - 1).unsqueeze(-1),
        expert_action.unsqueeze(-1) < num_actions,
    )


class SetImitationLoss(LossModule):
    """Behaviour cloning towards a set: ``-log sum_{a in S} softmax(Q(s))(a)`` (Q-values as logits).

    Any move of the accepted set ``S`` (``expert_moves``) is right, so the network need not learn
    the planner's arbitrary tie-breaking. States with an empty set (a 4-action network when only
    "stay" helps) are dropped. Also reports ``accuracy`` (argmax in S), ``exact`` (argmax = the
    teacher's own action) and ``stay_rate`` (argmax = stay, a 5-action network only), the
    failure mode of imitated fleet policies that freeze the warehouse.

    Args:
        network: maps ``observation`` ``[N, C, H, W]`` to Q-values ``[N, K]``.
        stay_action: the index of "stay".

    Examples:
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> loss = SetImitationLoss(PaperQNet(5, 5, (16, 16)))
        >>> batch = TensorDict(
        ...     {
        ...         "observation": torch.rand(8, 5, 16, 16),
        ...         "expert_action": torch.zeros(8, dtype=torch.long),
        ...         "expert_moves": torch.eye(5, dtype=torch.bool)[[0, 0, 1, 1, 2, 2, 3, 4]],
        ...     },
        ...     [8],
        ... )
        >>> sorted(loss(batch).keys())
        ['accuracy', 'exact', 'loss_imitation', 'stay_rate']
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the loss: ``observation``, ``expert_action``, ``expert_moves``."""

        observation: NestedKey = "observation"
        expert_action: NestedKey = "expert_action"
        expert_moves: NestedKey = "expert_moves"

    default_keys = _AcceptedKeys

    def __init__(self, network: nn.Module, stay_action: int = STAY) -> None:
        super().__init__()
        self.network = network
        self.stay_action = int(stay_action)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        logits = self.network(tensordict.get(keys.observation).float())
        moves = _target_set(
            logits.shape[-1],
            tensordict.get(keys.expert_action, None),
            tensordict.get(keys.expert_moves, None),
        )
        valid = moves.any(-1)
        logits, moves = logits[valid], moves[valid]
        loss = (logits.logsumexp(-1) - torch.where(moves, logits, -torch.inf).logsumexp(-1)).mean()
        greedy = logits.detach().argmax(-1)
        out = {
            "loss_imitation": loss,
            "accuracy": moves.gather(-1, greedy.unsqueeze(-1)).float().mean(),
            "stay_rate": (greedy == self.stay_action).float().mean(),
        }
        expert = tensordict.get(keys.expert_action, None)
        out["exact"] = (
            (greedy == expert[valid]).float().mean()
            if expert is not None
            else torch.tensor(math.nan)
        )
        return TensorDict(out, [])


class SetMarginLoss(LossModule):
    """DQfD's large-margin loss towards a set: ``max_a [Q(s, a) + l(a)] - max_{a in S} Q(s, a)``.

    ``l`` is 0 on the accepted set ``S`` and ``margin`` elsewhere (Hester et al. 2018), so after
    DDQN fine-tuning some move of ``S`` stays at least ``margin`` above every other action. It
    reads the Q-values from ``action_value`` when present (no second forward pass), else runs
    ``network`` on ``observation``.

    Args:
        network: maps ``observation`` to Q-values (used when ``action_value`` is absent).
        margin: the margin ``l`` off the set.

    Examples:
        >>> batch = TensorDict(
        ...     {"action_value": torch.tensor([[1.0, 0.0, 0.5]]), "expert_moves": torch.tensor([[False, True, True]])},
        ...     [1],
        ... )
        >>> SetMarginLoss(None, margin=0.8)(batch)["loss_margin"]  # max(1.8, 0, 0.5) - 0.5
        tensor(1.3000)
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the loss: ``observation``, ``action_value``, ``expert_action``,
        ``expert_moves``."""

        observation: NestedKey = "observation"
        action_value: NestedKey = "action_value"
        expert_action: NestedKey = "expert_action"
        expert_moves: NestedKey = "expert_moves"

    default_keys = _AcceptedKeys

    def __init__(self, network: nn.Module | None, margin: float = 0.8) -> None:
        super().__init__()
        self.network = network
        self.margin = float(margin)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        q = tensordict.get(keys.action_value, None)
        if q is None:
            if self.network is None:
                raise KeyError(
                    f"SetMarginLoss: no {keys.action_value!r} in the batch and no network to "
                    "compute it"
                )
            q = self.network(tensordict.get(keys.observation).float())
        value = margin_loss(
            q,
            tensordict.get(keys.expert_action, None),
            self.margin,
            tensordict.get(keys.expert_moves, None),
        )
        return TensorDict({"loss_margin": value}, [])


def margin_loss(
    q: torch.Tensor,
    expert_action: torch.Tensor | None,
    margin: float,
    expert_moves: torch.Tensor | None = None,
) -> torch.Tensor:
    """DQfD large-margin loss ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` (mean).

    With ``expert_moves`` (bool ``[..., >= A]``), every move of the set counts as the expert's:
    ``l`` is 0 on the set and ``Q(s, a_E)`` is the best value on the set. States with an empty
    set are ignored (0 if none is left).
    """
    moves = _target_set(q.shape[-1], expert_action, expert_moves)
    valid = moves.any(-1)
    q, moves = q[valid], moves[valid]
    if q.numel() == 0:
        return q.sum()
    penalty = torch.where(moves, 0.0, margin)
    q_expert = torch.where(moves, q, -torch.inf).amax(-1)
    return ((q + penalty).amax(-1) - q_expert).mean()


def behaviour_cloning_step(
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    max_grad_norm: float,
    loss_module: SetImitationLoss | None = None,
) -> tuple[float, float]:
    """One :class:`SetImitationLoss` step on ``batch``; returns loss, accuracy (argmax in S).

    Without ``expert_moves`` in the batch the set is the single ``expert_action``
    (cross-entropy).
    """
    loss_module = loss_module if loss_module is not None else SetImitationLoss(net)
    out = loss_module(batch)
    optimizer.zero_grad(set_to_none=True)
    out["loss_imitation"].backward()
    nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
    optimizer.step()
    return float(out["loss_imitation"].detach()), float(out["accuracy"])
