"""The objects a DQN run is built from: network, Q-value actors, objective, replay buffer.

Used by :func:`~sdqn_torchrl.training.train_dqn` (and re-exported from
:mod:`sdqn_torchrl.training.dqn`), the pipeline stages and the benchmarks: the Q-network of
``cfg.model``, the greedy :class:`~torchrl.modules.QValueActor` for the env's multi-agent keys
and :class:`FlatQValueActor` for the loss on per-AGV samples, torchrl's
:class:`~torchrl.objectives.DQNLoss` (``double_dqn=True, delay_value=True``) with its target
updater and a fused Adam, and the (prioritized) replay buffer.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import (
    Categorical,
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from sdqn_torchrl.modules import DuelingQNet, PaperQNet

__all__ = [
    "OBS",
    "seed_everything",
    "build_qnet",
    "FlatQValueActor",
    "make_qvalue_actor",
    "build_dqn_objective",
    "make_adam",
    "build_replay_buffer",
    "sync_target",
]

OBS = ("agents", "observation")


def seed_everything(seed: int) -> None:
    """Seed torch, NumPy (torchrl's prioritized sampler draws from it) and Python's RNG."""
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))
    random.seed(seed)


def build_qnet(cfg: Any, in_channels: int, num_actions: int, grid_shape) -> nn.Module:
    """The Q-network of ``cfg.model`` (``paper_qnet`` or ``dueling_qnet``)."""
    name = cfg.model.name
    if cfg.algo.name == "dueling_dqn" and name == "paper_qnet":
        name = "dueling_qnet"
    if name == "paper_qnet":
        return PaperQNet(
            in_channels, num_actions, grid_shape, bias=cfg.model.bias, init=cfg.model.init
        )
    if name == "dueling_qnet":
        return DuelingQNet(in_channels, num_actions, grid_shape, bias=cfg.model.bias)
    raise ValueError(f"model.name must be 'paper_qnet' or 'dueling_qnet', got {name!r}")


class FlatQValueActor(QValueActor):
    """A :class:`QValueActor` over flat keys whose forward calls the network directly.

    Same submodules, keys and parameter names as ``QValueActor(net, in_keys=["observation"],
    action_space="categorical")`` (so a loss or checkpoint built on one loads into the other),
    the same outputs (``action`` = argmax, ``action_value``, ``chosen_action_value``), without
    the generic ``TensorDictSequential`` / ``QValueModule`` dispatch: the value network of
    :class:`~torchrl.objectives.DQNLoss` runs three times per update, and that dispatch cost
    ~0.3 ms of learner CPU per call (``benchmarks/bench_training.py --collector``).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> actor = FlatQValueActor(
        ...     PaperQNet(5, 4), in_keys=["observation"], spec=Categorical(4),
        ...     action_space="categorical",
        ... )
        >>> out = actor(TensorDict(observation=torch.zeros(3, 5, 16, 16), batch_size=[3]))
        >>> out["action"].shape, out["action_value"].shape, out["chosen_action_value"].shape
        (torch.Size([3]), torch.Size([3, 4]), torch.Size([3, 1]))
    """

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        q = self.module[0].module(tensordict.get(self.in_keys[0]))
        action = torch.argmax(q, dim=-1)
        action_key, value_key, chosen_key = self.module[1].out_keys
        tensordict.set(action_key, action)
        tensordict.set(value_key, q)
        tensordict.set(chosen_key, q.gather(-1, action.unsqueeze(-1)))
        return tensordict


def make_qvalue_actor(net: nn.Module, num_actions: int, multi_agent: bool = True) -> QValueActor:
    """A greedy :class:`QValueActor` around ``net``.

    ``multi_agent=True`` reads ``("agents", "observation")`` and writes ``("agents", "action")``
    (what the env consumes); ``False`` uses flat keys, for the loss on per-agent samples
    (a :class:`FlatQValueActor`).
    """
    spec = Categorical(num_actions)
    if multi_agent:
        return QValueActor(
            net,
            in_keys=[OBS],
            spec=spec,
            action_space="categorical",
            action_key=("agents", "action"),
            action_value_key=("agents", "action_value"),
            chosen_action_value_key=("agents", "chosen_action_value"),
        )
    return FlatQValueActor(net, in_keys=["observation"], spec=spec, action_space="categorical")


def build_dqn_objective(
    algo: Any, value_actor: nn.Module
) -> tuple[DQNLoss, Any, torch.optim.Optimizer]:
    """``DQNLoss(double_dqn, delay_value)`` + target updater + Adam, as ``cfg.algo`` says.

    ``value_actor`` is a ``QValueActor`` over flat per-AGV samples (``make_qvalue_actor(...,
    multi_agent=False)``).
    """
    loss_module = DQNLoss(
        value_actor,
        loss_function=algo.loss_function,
        delay_value=True,
        double_dqn=True,
        action_space="categorical",
    )
    loss_module.make_value_estimator(gamma=algo.gamma)
    if algo.target_update == "hard":
        target_updater = HardUpdate(
            loss_module, value_network_update_interval=algo.hard_update_interval
        )
    elif algo.target_update == "soft":
        target_updater = SoftUpdate(loss_module, tau=algo.tau)
    else:
        raise ValueError(f"algo.target_update must be 'hard' or 'soft', got {algo.target_update!r}")
    optimizer = make_adam(loss_module.parameters(), lr=algo.lr)
    return loss_module, target_updater, optimizer


def make_adam(params, lr: float, fused: bool | None = None) -> torch.optim.Adam:
    """Adam with torch's fused kernel where every parameter is a CPU / CUDA float tensor.

    One fused kernel instead of a Python loop of ~10 ops per parameter tensor: the step cost
    1.6 ms less per update on the paper network at batch 64 (``benchmarks/bench_training.py``).
    Same algorithm and state (fp32 moments), so checkpoints load either way.
    """
    params = list(params)
    if fused is None:
        fused = bool(params) and all(
            p.device.type in ("cpu", "cuda") and p.dtype.is_floating_point for p in params
        )
    return torch.optim.Adam(params, lr=lr, fused=fused or None)


def build_replay_buffer(algo: Any, device: str | torch.device) -> TensorDictReplayBuffer:
    """The (prioritized) replay buffer of ``cfg.algo`` (``priority_key="td_error"``)."""
    storage = LazyTensorStorage(algo.buffer_size, device=device)
    if algo.prioritized:
        return TensorDictPrioritizedReplayBuffer(
            alpha=algo.alpha,
            beta=algo.beta,
            storage=storage,
            batch_size=algo.batch_size,
            priority_key="td_error",
        )
    return TensorDictReplayBuffer(storage=storage, batch_size=algo.batch_size)


def sync_target(target_updater: Any) -> None:
    """Copy the online network's weights into the target network now (a hard update)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Updated already initialized")
        target_updater.init_()
