"""Double DQN with prioritized replay and a target network on TorchRL (the paper's first stage).

The whole loop is :func:`train_dqn`, readable top to bottom: build env and networks, collect with
the torchrl collector of ``cfg.collector`` (:mod:`~sdqn_torchrl.training.collectors`: a
``Collector`` in this process by default, or worker processes / nodes), store every AGV's transition as a sample in a
:class:`~torchrl.data.TensorDictPrioritizedReplayBuffer`, optimise :class:`~torchrl.objectives.DQNLoss`
(``double_dqn=True, delay_value=True``), update priorities and the target network
(:func:`dqn_update`). Evaluation on the validation jobs, logging, checkpoints, signals and the
run's artefacts are the shared skeleton's (:class:`~sdqn_torchrl.training.loop.TrainingRun`);
the objects the run is built from are in :mod:`~sdqn_torchrl.training.dqn_setup` (re-exported
here).

Expert guidance (``cfg.algo.guided``): every visited state is labelled with the shortest-path
planner's action (the planner is a function of the state, so labels are free, DAgger style);
the Q-network is first pretrained by behaviour cloning (cross-entropy with the Q-values as
logits) on planner demonstrations and then on states its own greedy policy visits, and during
DDQN fine-tuning a DQfD large-margin loss keeps the expert's action on top.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.checkpoint import GlobalRNGState
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import DQNLoss

from sdqn_torchrl.streams import stream_seed
from sdqn_torchrl.training.allocator import configure_allocator
from sdqn_torchrl.training.checkpointing import VerifiedCheckpoint
from sdqn_torchrl.training.collectors import (
    collector_kind,
    make_collector,
    policy_weights,
    push_every,
    push_weights,
)
from sdqn_torchrl.training.dagger import dagger_pretrain, make_bc_state
from sdqn_torchrl.training.dqn_setup import (
    OBS,
    FlatQValueActor,
    build_dqn_objective,
    build_qnet,
    build_replay_buffer,
    make_adam,
    make_qvalue_actor,
    seed_everything,
    sync_target,
)
from sdqn_torchrl.training.env_factory import (
    make_eval_env,
    make_train_env,
    observation_channels,
    replay_action_key,
    training_shield,
)
from sdqn_torchrl.training.exploration import BatchedEGreedyModule, ChosenActionFirst
from sdqn_torchrl.training.guided import ExpertLabeller, agents_to_samples
from sdqn_torchrl.training.imitation import behaviour_cloning_step, margin_loss
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.loop import (
    TrainingRun,
    _write_eval,  # noqa: F401 (imported from here)
    check_batch,
    config_dict,
)
from sdqn_torchrl.training.precision import resolve_precision

__all__ = [
    "OBS",
    "seed_everything",
    "build_qnet",
    "make_qvalue_actor",
    "FlatQValueActor",
    "agents_to_samples",
    "ExpertLabeller",
    "behaviour_cloning_step",
    "margin_loss",
    "build_dqn_objective",
    "build_replay_buffer",
    "make_adam",
    "dqn_update",
    "train_dqn",
    "sync_target",
]

_GUIDED_STATS = ("dagger_exact", "dagger_set", "dagger_stay_rate", "teacher_stay_rate")


def dqn_update(
    sample: TensorDictBase,
    algo: Any,
    net: nn.Module,
    loss_module: DQNLoss,
    optimizer: torch.optim.Optimizer,
    target_updater: Any,
    buffer: TensorDictReplayBuffer,
) -> TensorDictBase:
    """One DQN step on a replay sample: loss (+ DQfD margin when guided), clipped Adam step,
    target update, priority update. Returns the loss tensordict."""
    loss_td = loss_module(sample)
    loss = loss_td["loss"]
    if algo.guided and algo.margin_weight > 0:
        q = net(sample.get("observation"))
        loss = loss + algo.margin_weight * margin_loss(
            q, sample.get("expert_action"), algo.margin, sample.get("expert_moves")
        )
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(loss_module.parameters(), algo.max_grad_norm)
    optimizer.step()
    target_updater.step()
    if algo.prioritized:
        buffer.update_tensordict_priority(sample)
    return loss_td


def train_dqn(cfg: Any, run_dir: str | Path, on_eval: Callable[[dict], None] | None = None) -> dict:
    """Train a (Double) DQN agent on the RMFS env described by ``cfg``; return the final metrics.

    Writes to ``run_dir``: ``checkpoints/`` (rotated, plus one on SIGINT/SIGTERM and at the end),
    ``eval.csv`` and ``learning_curve.png``, the logger's files, ``config.json``, ``policy.pt``
    (the final Q-network weights and architecture) and ``summary.json``.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or Hydra's DictConfig of it).
        run_dir: output directory.
        on_eval: callback receiving each evaluation row.

    Returns:
        The last evaluation row plus counters (frames, updates, wall-clock seconds).
    """
    algo = cfg.algo
    run_state: dict[str, Any] = {
        "frames": 0,
        "updates": 0,
        "episodes": 0,
        "bc_updates": 0,
        "wall_clock": 0.0,
        "eval_rows": [],
        "next_eval": 0,
        "phase": "bc" if algo.guided and algo.bc_updates else "rl",
    }
    run = TrainingRun(cfg, run_dir, run_state, on_eval)  # the shared skeleton (loop.py)
    configure_allocator(getattr(cfg, "allocator", "auto"))
    seed_everything(cfg.seed)
    device = torch.device(cfg.device)
    check_batch(cfg)

    # training jobs: the "train" stream of seed (never a validation or test job)
    env = make_train_env(cfg, cfg.env.num_envs, seed=stream_seed("train", cfg.seed), device=device)
    layout = env.base_env.layout
    num_actions = cfg.env.num_actions
    net = build_qnet(cfg, observation_channels(cfg), num_actions, layout.shape).to(device)
    if getattr(algo, "init_from", None):  # warm start, e.g. from another fleet size's network
        from sdqn_torchrl.training.policy_files import load_policy_weights

        load_policy_weights(algo.init_from, net)
    # bf16 forward passes of this net (collection, updates, evaluation); its outputs, the
    # targets, priorities, losses and the optimizer state stay fp32
    precision = resolve_precision(getattr(cfg, "precision", "auto"), device)
    if device.type == "cpu":
        # channels_last inputs and weights; collector=distributed keeps the weights contiguous
        # (gloo sends only contiguous tensors; in bf16 the per-call cast lays them out anyway)
        net.channels_last_(weights=collector_kind(cfg) != "distributed")
    net.set_precision(precision)
    actor = make_qvalue_actor(net, num_actions)
    eps_start = float(algo.eps_start)
    # torchrl's EGreedyModule with an O(1)-op annealing step (the same schedule, bit for bit)
    egreedy = BatchedEGreedyModule(
        env.full_action_spec_unbatched,
        eps_init=eps_start,
        eps_end=float(algo.eps_end),
        annealing_num_steps=int(algo.eps_frames),
        action_key=("agents", "action"),
    ).to(device)
    modules: list[nn.Module] = [actor, egreedy]
    if training_shield(algo) == "pibt":
        # the PIBT shield follows the action values: the explored action goes first
        modules.append(ChosenActionFirst())
    # shielded RL: the replay's action is what the shield executed, or the network's proposal
    replay_action = replay_action_key(algo)
    if algo.guided:
        modules.append(ExpertLabeller(layout, teacher=algo.teacher, seed=cfg.seed, device=device))
    # collection runs without autograd bookkeeping at all (the collector only disables grad)
    policy = InferencePolicy(*modules)

    loss_module, target_updater, optimizer = build_dqn_objective(
        algo, make_qvalue_actor(net, num_actions, multi_agent=False)
    )
    buffer = build_replay_buffer(algo, device)

    architecture = net.architecture()
    checkpoint = VerifiedCheckpoint(
        model=net,
        loss=loss_module,
        optimizer=optimizer,
        exploration=egreedy,
        run_state=run_state,
        architecture=architecture,
        rng=GlobalRNGState(),
        config={**config_dict(cfg), "resolved_precision": precision},
    )
    if cfg.save_buffer:
        checkpoint.register("replay_buffer", buffer)
    bc_state = None
    if algo.guided and algo.bc_updates:
        # behaviour cloning resumes with its own optimizer (and, like the replay buffer with
        # save_buffer=true, its demonstration buffer); the round counter is in run_state
        bc_state = make_bc_state(algo, net, device)
        checkpoint.register("bc_optimizer", bc_state["optimizer"])
        if cfg.save_buffer:
            checkpoint.register("demo_buffer", bc_state["demo"])
    run.start(checkpoint, architecture, eval_env=make_eval_env(cfg, device=device))

    def evaluate() -> dict:
        extra = {
            "bc_accuracy": run_state.get("bc_accuracy", math.nan),
            # guided: held-out agreement with the teacher and the network's stay rate (DAgger)
            **{k: run_state[k] for k in _GUIDED_STATS if k in run_state},
        }
        return run.evaluate(actor, net, architecture, counters=("bc_updates",), extra=extra)

    with run:
        # ---- stage 0 (guided): behaviour cloning on planner-labelled states
        if run_state["phase"] == "bc":
            dagger_pretrain(cfg, env, actor, net, run, evaluate, bc_state=bc_state)
            if not run.stop.requested:
                run_state["phase"] = "rl"
                # the pretrained greedy policy explores little: start epsilon low
                egreedy.eps.fill_(min(eps_start, 0.1))
                # the target network was built from the weights before behaviour cloning:
                # bootstrap the fine-tuning from the cloned network, not from its random init
                sync_target(target_updater)
        elif (
            getattr(algo, "init_from", None)
            and not run_state["eval_rows"]
            and algo.total_frames > run_state["frames"]
        ):
            # fine-tuning an existing network: score it on the validation jobs first, so
            # policy_best.pt starts as that network and fine-tuning can only replace it by a
            # better one (keep-best)
            evaluate()
            run_state["next_eval"] = run_state["frames"] + cfg.eval.every_frames
        # ---- stage 1: (Double) DQN
        if algo.total_frames > run_state["frames"] and not run.stop.requested:
            # cfg.collector: in this process, or worker processes / nodes that collect while
            # this loop updates (training/collectors.py); the loop below is the same for all
            kind = collector_kind(cfg)
            collector = make_collector(
                cfg,
                policy,
                env if kind == "single" else None,
                # a resumed run continues on fresh jobs
                seed=stream_seed("train", cfg.seed + run_state["updates"]),
                init_random_frames=max(0, algo.init_random_frames - run_state["frames"])
                if not algo.guided
                else 0,
                device=device,
            )
            if kind == "single":
                collector.set_seed(cfg.seed + run_state["updates"])
            weights = policy_weights(policy)  # the live tensors, read at every push
            every = push_every(cfg)
            loss_td = None
            for batches, batch in enumerate(collector, 1):
                frames = batch.numel()
                run_state["frames"] += frames
                run_state["episodes"] += int(batch.get(("next", "done")).sum())
                egreedy.step(frames)
                buffer.extend(
                    agents_to_samples(batch, with_expert=algo.guided, executed_key=replay_action)
                )
                updated = len(buffer) >= algo.batch_size
                for _ in range(algo.updates_per_batch if updated else 0):
                    loss_td = dqn_update(
                        buffer.sample().to(device),
                        algo,
                        net,
                        loss_module,
                        optimizer,
                        target_updater,
                        buffer,
                    )
                    run_state["updates"] += 1
                if batches % every == 0:  # weights and epsilon to the workers
                    push_weights(collector, weights)

                def stats(updated=updated, loss_td=loss_td) -> dict:
                    loss = float(loss_td["loss"].detach()) if updated else math.nan
                    return {"train/loss": loss, "train/epsilon": float(egreedy.eps)}

                postfix = {"eps": f"{float(egreedy.eps):.2f}", "upd": run_state["updates"]}
                if run.end_of_batch(frames, batch, stats, postfix, evaluate):
                    break
            collector.shutdown()
        run.finish(evaluate, final_step=run_state["frames"] + run_state["bc_updates"])
    return run.close(
        net,
        architecture,
        {
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "bc_updates": run_state["bc_updates"],
            "epsilon": float(egreedy.eps),
            "next_eval": run_state["next_eval"],
            "wall_clock": round(run_state["wall_clock"], 1),
            "interrupted": run.stop.requested,
            "precision": precision,
            "run_dir": str(run.run_dir),
        },
    )
