"""Value decomposition on TorchRL: the team's Q-value mixed from the AGVs' (VDN, QMIX).

What VDN (:mod:`~sdqn_torchrl.training.vdn`) and QMIX (:mod:`~sdqn_torchrl.training.qmix`) share,
the way torchrl's multi-agent examples build them: one Q-network shared by all AGVs (a
:class:`~torchrl.modules.QValueActor` on the env's ``("agents", ...)`` keys), a mixer
(:class:`~torchrl.modules.models.multiagent.Mixer`) turning every AGV's chosen action value
``("agents", "chosen_action_value")`` into the team's ``"chosen_action_value"``, and
:class:`~torchrl.objectives.multiagent.QMixerLoss` fitting it to the one-step target on the team
reward (the sum of the AGVs' rewards) with target networks (of the Q-network and the mixer).
The team's episode is the warehouse's: a leg end is not terminal for the team (the AGV drives on
to its next leg), only the root ``"terminated"`` (job done, or a collision-limit end) stops the
bootstrap.

Shielded training (``algo.shield``, ``algo.shield_action``, ``algo.step_cost``,
``algo.override_penalty``: :class:`~sdqn_torchrl.config.algo.ShieldedTraining`) uses DDQN's
plumbing: the env of :func:`~sdqn_torchrl.training.env_factory.make_train_env`, the Q-values as
the PIBT shield's preferences (:class:`~sdqn_torchrl.training.exploration.ChosenActionFirst`
puts the explored action first) and, with ``shield_action=executed``, the executed joint action
in the replay (:func:`team_transitions`).

The loop is :func:`train_value_decomposition`, on the skeleton every training loop shares
(:class:`~sdqn_torchrl.training.loop.TrainingRun`): the DQN run's env, network, exploration,
collector, evaluation and checkpoints, and one replay sample per warehouse-step (every AGV's
planes, plus the global state for a mixer that reads one) instead of one per AGV.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.checkpoint import GlobalRNGState
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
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
from sdqn_torchrl.training.env_factory import (
    make_eval_env,
    make_train_env,
    observation_channels,
    replay_action_key,
    training_shield,
)
from sdqn_torchrl.training.exploration import BatchedEGreedyModule, ChosenActionFirst
from sdqn_torchrl.training.global_state import STATE, add_global_state
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.loop import TrainingRun, check_batch, config_dict

__all__ = [
    "AGENT_VALUE",
    "TEAM_VALUE",
    "MixerFactory",
    "build_mixer_objective",
    "team_transitions",
    "train_value_decomposition",
]

#: every AGV's chosen action value, written by the Q-network's actor (read by the mixer)
AGENT_VALUE = ("agents", "chosen_action_value")
#: the team's value, written by the mixer (torchrl's default key of ``QMixerLoss``)
TEAM_VALUE = "chosen_action_value"

#: ``(cfg, num_agvs, device) -> mixer``: a :class:`TensorDictModule` writing :data:`TEAM_VALUE`
MixerFactory = Callable[[Any, int, torch.device], TensorDictModule]


def build_mixer_objective(
    algo: Any, net: nn.Module, mixer: TensorDictModule, num_actions: int
) -> tuple[QMixerLoss, Any, torch.optim.Optimizer]:
    """``QMixerLoss`` over ``net`` and ``mixer`` + target updater + Adam, as ``algo`` says.

    The loss reads ``("agents", "observation" | "action")`` ``[B, A, ...]``, whatever the mixer
    reads (e.g. ``"state"``) and the team's ``("next", "reward" | "done" | "terminated")``
    ``[B, 1]`` (see :func:`team_transitions`). Adam optimises the Q-network and the mixer.

    Examples:
        >>> import torch
        >>> from torchrl.modules.models.multiagent import VDNMixer
        >>> from sdqn_torchrl.config import VDNConfig
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> mixer = TensorDictModule(VDNMixer(n_agents=2, device="cpu"),
        ...                          in_keys=[AGENT_VALUE], out_keys=[TEAM_VALUE])
        >>> loss, updater, adam = build_mixer_objective(VDNConfig(), PaperQNet(5, 5), mixer, 5)
        >>> type(loss).__name__, type(updater).__name__
        ('QMixerLoss', 'HardUpdate')
    """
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


def team_transitions(
    batch: TensorDictBase, global_state: bool = False, executed_key: NestedKey | None = None
) -> TensorDict:
    """One replay sample per warehouse-step: what ``QMixerLoss`` reads, flattened to ``[M]``.

    Keeps every AGV's ``("agents", "observation" | "action")`` and the next planes, and writes
    the team reward ``("next", "reward")`` ``[M, 1]`` (the sum of the AGVs' rewards) beside the
    root ``("next", "done" | "terminated")``; with ``global_state`` also the warehouse's
    ``"state"`` and ``("next", "state")`` (:func:`~sdqn_torchrl.training.global_state.
    warehouse_state`, bool). Everything else of the batch (the compact state, the per-agent leg
    flags) stays out of the replay.

    ``executed_key``: shielded training. ``None`` keeps the policy's joint action (the
    proposal); a key of the step's ``"next"`` (the training shield's ``executed_action_key``,
    :data:`~sdqn_torchrl.training.env_factory.EXECUTED_ACTION`) stores the joint action the
    shield executed as ``("agents", "action")``, so the team's TD target is attached to the
    joint action that produced the next state.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> cfg = TrainConfig()
        >>> cfg.env.num_agvs = 2
        >>> batch = make_env(cfg, batch_size=3, seed=0).rollout(4, break_when_any_done=False)
        >>> sample = team_transitions(batch, global_state=True)
        >>> sample.batch_size, sample["next", "reward"].shape, sample["state"].shape
        (torch.Size([12]), torch.Size([12, 1]), torch.Size([12, 7, 16, 16]))
    """
    nxt = batch.get("next")
    reward = nxt.get(("agents", "reward")).sum(-2)  # [*B, A, 1] -> [*B, 1]
    current = {"agents": batch.get("agents").select("observation", "action")}
    if executed_key is not None:
        executed = nxt.get(executed_key, None)
        if executed is None:
            raise KeyError(
                f"team_transitions: no ('next', {executed_key!r}) in the batch: the training env "
                "needs a SafetyFilter with executed_action_key set (make_train_env does it)."
            )
        current["agents"].set("action", executed)
    following = {
        "agents": nxt.get("agents").select("observation"),
        "reward": reward,
        "done": nxt.get("done"),
        "terminated": nxt.get("terminated"),
    }
    if global_state:
        add_global_state(batch)
        current[STATE] = batch.get(STATE)
        following[STATE] = nxt.get(STATE)
    sample = TensorDict(
        {**current, "next": TensorDict(following, batch_size=batch.batch_size)},
        batch_size=batch.batch_size,
    )
    return sample.reshape(-1)


def train_value_decomposition(
    cfg: Any,
    run_dir: str | Path,
    on_eval: Callable[[dict], None] | None,
    *,
    name: str,
    make_mixer: MixerFactory,
    global_state: bool,
) -> dict:
    """The VDN / QMIX loop: train the shared Q-network through ``make_mixer``'s mixer.

    Writes to ``run_dir`` what :func:`~sdqn_torchrl.training.train_dqn` writes: ``checkpoints/``
    (the Q-network, the mixer inside the loss, optimiser, exploration, RNG), ``eval.csv``,
    ``learning_curve.png``, the logger's files, ``config.json``, ``policy.pt`` and
    ``policy_best.pt`` (the shared Q-network: its greedy policy runs in every AGV, so the
    evaluation, conversion and export stages take it as they take a DDQN network) and
    ``summary.json``.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or Hydra's DictConfig of it).
        run_dir: output directory.
        on_eval: callback receiving each evaluation row.
        name: the algorithm (``cfg.algo.name`` must be it; the checkpoint records it).
        make_mixer: builds the mixer.
        global_state: the replay keeps the warehouse state the mixer reads.

    Returns:
        The last evaluation row plus counters (frames, updates, wall-clock seconds) and the last
        update's loss.
    """
    algo = cfg.algo
    if str(algo.name) != name:
        raise ValueError(
            f"train_{name} handles algo.name {name!r}, got {algo.name!r}: use algo={name}"
        )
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
    modules: list[nn.Module] = [actor, egreedy]
    if training_shield(algo) == "pibt":
        # the PIBT shield follows the Q-values: the explored action goes first (as DDQN's)
        modules.append(ChosenActionFirst())
    # shielded training: the replay's joint action is the executed one, or the proposal
    replay_action = replay_action_key(algo)
    policy = InferencePolicy(*modules)
    mixer = make_mixer(cfg, num_agvs, device)
    loss_module, target_updater, optimizer = build_mixer_objective(algo, net, mixer, num_actions)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(algo.buffer_size, device=device), batch_size=algo.batch_size
    )

    policy_architecture = net.architecture()
    # the algorithm is part of what a resumed run must match (a DDQN checkpoint is not VDN's)
    architecture = {**policy_architecture, "algo": name, "num_agvs": int(num_agvs)}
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
                buffer.extend(
                    team_transitions(batch, global_state=global_state, executed_key=replay_action)
                )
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
            "algo": name,
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "loss": run_state["loss"],
            "epsilon": float(egreedy.eps),
            "wall_clock": round(run_state["wall_clock"], 1),
            "interrupted": run.stop.requested,
            "run_dir": str(run.run_dir),
        },
    )
