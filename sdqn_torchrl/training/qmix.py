"""QMIX on TorchRL: the AGVs' Q-values mixed monotonically, conditioned on the warehouse state.

QMIX (Rashid et al., 2018) the way torchrl's multi-agent examples build it: the Q-network shared
by all AGVs and the loss of VDN (:mod:`~sdqn_torchrl.training.value_decomposition`), with
torchrl's :class:`~torchrl.modules.models.multiagent.QMixer` instead of the sum: a hypernetwork
reads the warehouse's global state and produces non-negative mixing weights, so the team's value
is a monotonic function of every AGV's chosen value (each AGV's greedy action stays the team's)
whose shape depends on where everybody is.

The global state is :func:`~sdqn_torchrl.training.global_state.warehouse_state`: agent-ordered
one-hot planes of every AGV's cell, target and load plus the pod map, ``[3 A + 1, H, W]``,
flattened by the mixer. The replay keeps it as bool; the mixer casts it to the values' dtype.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules.models.multiagent import QMixer
from torchrl.objectives.multiagent import QMixerLoss

from sdqn_torchrl.envs import WarehouseLayout
from sdqn_torchrl.training.global_state import STATE, state_channels
from sdqn_torchrl.training.value_decomposition import (
    AGENT_VALUE,
    TEAM_VALUE,
    build_mixer_objective,
    train_value_decomposition,
)

__all__ = ["StateQMixer", "build_qmix_objective", "make_qmix_mixer", "train_qmix"]


class StateQMixer(QMixer):
    """torchrl's :class:`~torchrl.modules.models.multiagent.QMixer` on a boolean state.

    The global state is stored as bool (a quarter of float32's replay memory); the hypernetwork's
    linear layers need the values' dtype, so the state is cast here, once per mixing.

    Examples:
        >>> import torch
        >>> mixer = StateQMixer(state_shape=(7, 4, 4), mixing_embed_dim=8, n_agents=2, device="cpu")
        >>> mixer(torch.zeros(5, 2, 1), torch.zeros(5, 7, 4, 4, dtype=torch.bool)).shape
        torch.Size([5, 1])
    """

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return super().mix(chosen_action_value, state.to(chosen_action_value.dtype))


def make_qmix_mixer(cfg: Any, num_agvs: int, device: str | torch.device) -> TensorDictModule:
    """:class:`StateQMixer` over the state of ``cfg.env.layout`` with ``algo.mixing_embed_dim``.

    Reads ``("agents", "chosen_action_value")`` ``[*B, A, 1]`` and ``"state"``
    ``[*B, 3 A + 1, H, W]``; writes the team's ``"chosen_action_value"`` ``[*B, 1]``.

    Examples:
        >>> from sdqn_torchrl.config import QMIXConfig, TrainConfig
        >>> mixer = make_qmix_mixer(TrainConfig(algo=QMIXConfig()), 2, "cpu")
        >>> mixer.in_keys, mixer.module.state_dim
        ([('agents', 'chosen_action_value'), 'state'], 1792)
    """
    embed = int(cfg.algo.mixing_embed_dim)
    if embed < 1:
        raise ValueError(f"algo.mixing_embed_dim must be >= 1, got {embed}")
    shape = WarehouseLayout.load(cfg.env.layout).shape
    return TensorDictModule(
        StateQMixer(
            state_shape=(state_channels(num_agvs), *shape),
            mixing_embed_dim=embed,
            n_agents=num_agvs,
            device=device,
        ),
        in_keys=[AGENT_VALUE, STATE],
        out_keys=[TEAM_VALUE],
    )


def build_qmix_objective(
    cfg: Any, net: nn.Module, num_agvs: int, num_actions: int
) -> tuple[QMixerLoss, Any, torch.optim.Optimizer]:
    """``QMixerLoss`` over ``net`` with :func:`make_qmix_mixer`'s mixer + target updater + Adam.

    The loss reads what VDN's reads (:func:`~sdqn_torchrl.training.value_decomposition.
    team_transitions`) plus ``"state"`` and ``("next", "state")``.

    Examples:
        >>> from sdqn_torchrl.config import QMIXConfig, TrainConfig
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> from sdqn_torchrl.training import make_env
        >>> from sdqn_torchrl.training.value_decomposition import team_transitions
        >>> cfg = TrainConfig(algo=QMIXConfig())
        >>> cfg.env.num_agvs = 2
        >>> loss, _, _ = build_qmix_objective(cfg, PaperQNet(5, 5), num_agvs=2, num_actions=5)
        >>> batch = make_env(cfg, batch_size=2, seed=0).rollout(3, break_when_any_done=False)
        >>> loss(team_transitions(batch, global_state=True))["loss"].shape
        torch.Size([])
    """
    mixer = make_qmix_mixer(cfg, num_agvs, next(net.parameters()).device)
    return build_mixer_objective(cfg.algo, net, mixer, num_actions)


def train_qmix(
    cfg: Any, run_dir: str | Path, on_eval: Callable[[dict], None] | None = None
) -> dict:
    """Train QMIX (``algo=qmix``) on the RMFS env of ``cfg``; return the final metrics.

    Writes to ``run_dir`` what :func:`~sdqn_torchrl.training.vdn.train_vdn` writes; the
    checkpoints hold the mixer too (inside the loss), ``policy.pt`` the shared Q-network.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or Hydra's DictConfig of it) with
            ``algo`` a :class:`~sdqn_torchrl.config.QMIXConfig`.
        run_dir: output directory.
        on_eval: callback receiving each evaluation row.

    Returns:
        The last evaluation row plus counters (frames, updates, wall-clock seconds) and the last
        update's loss.

    Examples:
        >>> import tempfile
        >>> from sdqn_torchrl.config import QMIXConfig, TrainConfig
        >>> algo = QMIXConfig(total_frames=32, frames_per_batch=32, init_random_frames=0,
        ...                   batch_size=8)
        >>> cfg = TrainConfig(algo=algo, progress=False)
        >>> cfg.env.num_envs, cfg.env.num_agvs, cfg.eval.jobs, cfg.eval.max_steps = 4, 2, 1, 10
        >>> summary = train_qmix(cfg, tempfile.mkdtemp())
        >>> summary["algo"], summary["frames"], summary["updates"]
        ('qmix', 32, 2)
    """
    return train_value_decomposition(
        cfg, run_dir, on_eval, name="qmix", make_mixer=make_qmix_mixer, global_state=True
    )
