"""VDN on TorchRL: the AGVs' Q-values summed into the team's value (``algo=vdn``).

Value decomposition (Sunehag et al., 2018) the way torchrl's multi-agent examples build it: one
Q-network shared by all AGVs, :class:`~torchrl.modules.models.multiagent.VDNMixer` summing every
AGV's chosen action value into the team's ``"chosen_action_value"``, and
:class:`~torchrl.objectives.multiagent.QMixerLoss` fitting it to the one-step target on the team
reward (the sum of the AGVs' rewards) with target networks. The sum needs no global state. The
loop, the replay samples and the objective are value decomposition's
(:mod:`~sdqn_torchrl.training.value_decomposition`, shared with QMIX).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules.models.multiagent import VDNMixer
from torchrl.objectives.multiagent import QMixerLoss

from sdqn_torchrl.training.value_decomposition import (
    AGENT_VALUE,
    TEAM_VALUE,
    build_mixer_objective,
    team_transitions,
    train_value_decomposition,
)

__all__ = ["build_vdn_objective", "make_vdn_mixer", "team_transitions", "train_vdn"]


def make_vdn_mixer(cfg: Any, num_agvs: int, device: str | torch.device) -> TensorDictModule:
    """torchrl's ``VDNMixer`` on the agent keys: the team's value is the sum of the AGVs'.

    ``cfg`` is unused (the sum has no parameters); it keeps the signature of
    :data:`~sdqn_torchrl.training.value_decomposition.MixerFactory`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mixer = make_vdn_mixer(None, 2, "cpu")
        >>> td = TensorDict({"agents": {"chosen_action_value": torch.ones(3, 2, 1)}}, [3])
        >>> mixer(td)["chosen_action_value"].squeeze(-1)
        tensor([2., 2., 2.])
    """
    return TensorDictModule(
        VDNMixer(n_agents=num_agvs, device=device), in_keys=[AGENT_VALUE], out_keys=[TEAM_VALUE]
    )


def build_vdn_objective(
    algo: Any, net: nn.Module, num_agvs: int, num_actions: int
) -> tuple[QMixerLoss, Any, torch.optim.Optimizer]:
    """``QMixerLoss`` over ``net`` with a ``VDNMixer`` + target updater + Adam, as ``algo`` says.

    The loss reads ``("agents", "observation" | "action")`` ``[B, A, ...]`` and the team's
    ``("next", "reward" | "done" | "terminated")`` ``[B, 1]`` (see :func:`team_transitions`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from sdqn_torchrl.config import VDNConfig
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> loss, _, _ = build_vdn_objective(VDNConfig(), PaperQNet(5, 5), num_agvs=3, num_actions=5)
        >>> sample = team_transitions(TensorDict({
        ...     "agents": {"observation": torch.zeros(4, 3, 5, 16, 16),
        ...                "action": torch.zeros(4, 3, dtype=torch.long)},
        ...     "next": {"agents": {"observation": torch.zeros(4, 3, 5, 16, 16),
        ...                         "reward": torch.ones(4, 3, 1)},
        ...              "done": torch.zeros(4, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(4, 1, dtype=torch.bool)},
        ... }, [4]))
        >>> sample["next", "reward"][0], loss(sample)["loss"].shape
        (tensor([3.]), torch.Size([]))
    """
    mixer = make_vdn_mixer(None, num_agvs, next(net.parameters()).device)
    return build_mixer_objective(algo, net, mixer, num_actions)


def train_vdn(cfg: Any, run_dir: str | Path, on_eval: Callable[[dict], None] | None = None) -> dict:
    """Train VDN (``algo=vdn``) on the RMFS env of ``cfg``; return the final metrics.

    Writes to ``run_dir`` what :func:`~sdqn_torchrl.training.train_dqn` writes (see
    :func:`~sdqn_torchrl.training.value_decomposition.train_value_decomposition`); ``policy.pt``
    is the shared Q-network, which the evaluation, conversion and export stages take as they take
    a DDQN network.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or Hydra's DictConfig of it) with
            ``algo`` a :class:`~sdqn_torchrl.config.VDNConfig`.
        run_dir: output directory.
        on_eval: callback receiving each evaluation row.

    Returns:
        The last evaluation row plus counters (frames, updates, wall-clock seconds) and the last
        update's loss.

    Examples:
        >>> import tempfile
        >>> from sdqn_torchrl.config import TrainConfig, VDNConfig
        >>> algo = VDNConfig(total_frames=32, frames_per_batch=32, init_random_frames=0,
        ...                  batch_size=8)
        >>> cfg = TrainConfig(algo=algo, progress=False)
        >>> cfg.env.num_envs, cfg.env.num_agvs, cfg.eval.jobs, cfg.eval.max_steps = 4, 2, 1, 10
        >>> summary = train_vdn(cfg, tempfile.mkdtemp())
        >>> summary["algo"], summary["frames"], summary["updates"]
        ('vdn', 32, 2)
    """
    return train_value_decomposition(
        cfg, run_dir, on_eval, name="vdn", make_mixer=make_vdn_mixer, global_state=False
    )
