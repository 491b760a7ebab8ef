"""VDN on TorchRL: the AGVs' Q-values summed into the team's value (``algo=vdn``).

Value decomposition (Sunehag et al., 2018) the way torchrl's multi-agent examples build it: one
Q-network shared by all AGVs (a :class:`~torchrl.modules.QValueActor` on the env's
``("agents", ...)`` keys), :class:`~torchrl.modules.models.multiagent.VDNMixer` summing every
AGV's chosen action value into the team's ``"chosen_action_value"``, and
:class:`~torchrl.objectives.multiagent.QMixerLoss` fitting it to the one-step target on the team
reward (the sum of the AGVs' rewards) with target networks. The team's episode is the
warehouse's: a leg end is not terminal for the team (the AGV drives on to its next leg), only
the root ``"terminated"`` (job done, or a collision-limit end) stops the bootstrap.

The loop is :func:`train_vdn`, on the skeleton every training loop shares
(:class:`~sdqn_torchrl.training.loop.TrainingRun`): the DQN run's env, network, exploration and
collector, and one replay sample per warehouse-step (every AGV's planes) instead of one per AGV.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.checkpoint import GlobalRNGState
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules.models.multiagent import VDNMixer
from torchrl.objectives import HardUpdate, SoftUpdate
from torchrl.objectives.multiagent import QMixerLoss

from sdqn_torchrl.streams import stream_seed
from sdqn_torchrl.training.checkpointing import VerifiedCheckpoint
from sdqn_torchrl.training.collectors import (
    collector_kind,
    make_collector,
    policy_weights,
    push_every,
    push_weights,
)
from sdqn_torchrl.training.dqn_setup import (
    build_qnet,
    make_adam,
    make_qvalue_actor,
    seed_everything,
)
from sdqn_torchrl.training.env_factory import make_eval_env, make_train_env, observation_channels
from sdqn_torchrl.training.exploration import BatchedEGreedyModule
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.loop import TrainingRun, check_batch, config_dict

__all__ = ["build_vdn_objective", "team_transitions", "train_vdn"]

#: the team's value, written by the mixer (torchrl's default key of ``QMixerLoss``)
TEAM_VALUE = "chosen_action_value"


def build_vdn_objective(
    algo: Any, net: nn.Module, num_agvs: int, num_actions: int
) -> tuple[QMixerLoss, Any, torch.optim.Optimizer]:
    """``QMixerLoss`` over ``net`` with a ``VDNMixer`` + target updater + Adam, as ``algo`` says.

    The loss reads ``("agents", "observation" | "action")`` ``[B, A, ...]`` and the team's
    ``("next", "reward" | "done" | "terminated")`` ``[B, 1]`` (see :func:`team_transitions`).

    Examples:
        >>> import torch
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
    mixer = TensorDictModule(
        VDNMixer(n_agents=num_agvs, device=next(net.parameters()).device),
        in_keys=[("agents", "chosen_action_value")],
        out_keys=[TEAM_VALUE],
    )
    loss_module = QMixerLoss(
        make_qvalue_actor(net, num_actions),  # the env's multi-agent keys
        mixer,
        loss_function=str(algo.loss_function),
        delay_value=True,
        action_space="categorical",
    )
    loss_module.make_value_estimator(gamma=float(algo.gamma))
    if algo.target_update == "hard":
        target_updater = HardUpdate(
            loss_module, value_network_update_interval=algo.hard_update_interval
        )
    elif algo.target_update == "soft":
        target_updater = SoftUpdate(loss_module, tau=algo.tau)
    else:
        raise ValueError(f"algo.target_update must be 'hard' or 'soft', got {algo.target_update!r}")
    return loss_module, target_updater, make_adam(loss_module.parameters(), lr=algo.lr)


def team_transitions(batch: TensorDictBase) -> TensorDict:
    """One replay sample per warehouse-step: what ``QMixerLoss`` reads, flattened to ``[M]``.

    Keeps every AGV's ``("agents", "observation" | "action")`` and the next planes, and writes
    the team reward ``("next", "reward")`` ``[M, 1]`` (the sum of the AGVs' rewards) beside the
    root ``("next", "done" | "terminated")``; everything else of the batch (the compact state,
    the per-agent leg flags) stays out of the replay.
    """
    nxt = batch.get("next")
    reward = nxt.get(("agents", "reward")).sum(-2)  # [*B, A, 1] -> [*B, 1]
    sample = TensorDict(
        {
            "agents": batch.get("agents").select("observation", "action"),
            "next": TensorDict(
                {
                    "agents": nxt.get("agents").select("observation"),
                    "reward": reward,
                    "done": nxt.get("done"),
                    "terminated": nxt.get("terminated"),
                },
                batch_size=batch.batch_size,
            ),
        },
        batch_size=batch.batch_size,
    )
    return sample.reshape(-1)


def train_vdn(cfg: Any, run_dir: str | Path, on_eval: Callable[[dict], None] | None = None) -> dict:
    """Train VDN (``algo=vdn``) on the RMFS env of ``cfg``; return the final metrics.

    Writes to ``run_dir`` what :func:`~sdqn_torchrl.training.train_dqn` writes: ``checkpoints/``,
    ``eval.csv``, ``learning_curve.png``, the logger's files, ``config.json``, ``policy.pt`` and
    ``policy_best.pt`` (the shared Q-network: its greedy policy runs in every AGV, so the
    evaluation, conversion and export stages take it as they take a DDQN network) and
    ``summary.json``.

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
    algo = cfg.algo
    if str(algo.name) != "vdn":
        raise ValueError(f"train_vdn handles algo.name 'vdn', got {algo.name!r}: use algo=vdn")
    run_state: dict[str, Any] = {
        "frames": 0,
        "updates": 0,
        "episodes": 0,
        "wall_clock": 0.0,
        "eval_rows": [],
        "next_eval": 0,
        "loss": math.nan,
    }
    run = TrainingRun(cfg, run_dir, run_state, on_eval)  # the shared skeleton (loop.py)
    seed_everything(cfg.seed)
    device = torch.device(cfg.device)
    check_batch(cfg)

    # training jobs: the "train" stream of seed (never a validation or test job)
    env = make_train_env(cfg, cfg.env.num_envs, seed=stream_seed("train", cfg.seed), device=device)
    layout = env.base_env.layout
    num_agvs, num_actions = cfg.env.num_agvs, cfg.env.num_actions
    net = build_qnet(cfg, observation_channels(cfg), num_actions, layout.shape).to(device)
    actor = make_qvalue_actor(net, num_actions)
    egreedy = BatchedEGreedyModule(
        env.full_action_spec_unbatched,
        eps_init=float(algo.eps_start),
        eps_end=float(algo.eps_end),
        annealing_num_steps=int(algo.eps_frames),
        action_key=("agents", "action"),
    ).to(device)
    policy = InferencePolicy(actor, egreedy)
    loss_module, target_updater, optimizer = build_vdn_objective(algo, net, num_agvs, num_actions)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(algo.buffer_size, device=device), batch_size=algo.batch_size
    )

    policy_architecture = net.architecture()
    # the algorithm is part of what a resumed run must match (a DDQN checkpoint is not VDN's)
    architecture = {**policy_architecture, "algo": "vdn", "num_agvs": int(num_agvs)}
    checkpoint = VerifiedCheckpoint(
        model=net,
        loss=loss_module,
        optimizer=optimizer,
        exploration=egreedy,
        run_state=run_state,
        architecture=architecture,
        rng=GlobalRNGState(),
        config=config_dict(cfg),
    )
    if cfg.save_buffer:
        checkpoint.register("replay_buffer", buffer)
    run.start(checkpoint, architecture, eval_env=make_eval_env(cfg, device=device))

    def evaluate() -> dict:
        return run.evaluate(actor, net, policy_architecture)

    def update() -> float:
        sample = buffer.sample().to(device)
        loss = loss_module(sample)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(loss_module.parameters(), algo.max_grad_norm)
        optimizer.step()
        target_updater.step()
        run_state["updates"] += 1
        return float(loss.detach())

    with run:
        if algo.total_frames > run_state["frames"] and not run.stop.requested:
            kind = collector_kind(cfg)
            collector = make_collector(
                cfg,
                policy,
                env if kind == "single" else None,
                # a resumed run continues on fresh jobs
                seed=stream_seed("train", cfg.seed + run_state["updates"]),
                init_random_frames=max(0, algo.init_random_frames - run_state["frames"]),
                device=device,
            )
            if kind == "single":
                collector.set_seed(cfg.seed + run_state["updates"])
            weights = policy_weights(policy)
            every = push_every(cfg)
            for batches, batch in enumerate(collector, 1):
                frames = batch.numel()
                run_state["frames"] += frames
                run_state["episodes"] += int(batch.get(("next", "done")).sum())
                egreedy.step(frames)
                buffer.extend(team_transitions(batch))
                if len(buffer) >= algo.batch_size:
                    for _ in range(algo.updates_per_batch):
                        run_state["loss"] = update()
                if batches % every == 0:  # weights and epsilon to the workers
                    push_weights(collector, weights)
                stats = {"train/loss": run_state["loss"], "train/epsilon": float(egreedy.eps)}
                postfix = {"eps": f"{float(egreedy.eps):.2f}", "upd": run_state["updates"]}
                if run.end_of_batch(frames, batch, lambda s=stats: s, postfix, evaluate):
                    break
            collector.shutdown()
        run.finish(evaluate, final_step=run_state["frames"])
    return run.close(
        net,
        policy_architecture,
        {
            "algo": "vdn",
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "loss": run_state["loss"],
            "epsilon": float(egreedy.eps),
            "wall_clock": round(run_state["wall_clock"], 1),
            "interrupted": run.stop.requested,
            "run_dir": str(run.run_dir),
        },
    )
