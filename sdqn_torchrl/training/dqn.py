"""Double DQN with prioritized replay and a target network on TorchRL (the paper's first stage).

The whole loop is :func:`train_dqn`, readable top to bottom: build env and networks, collect with
the torchrl collector of ``cfg.collector`` (:mod:`~sdqn_torchrl.training.collectors`: a
``Collector`` in this process by default, or worker processes / nodes), store every AGV's transition as a sample in a
:class:`~torchrl.data.TensorDictPrioritizedReplayBuffer`, optimise :class:`~torchrl.objectives.DQNLoss`
(``double_dqn=True, delay_value=True``), update priorities and the target network, evaluate the
greedy policy on fresh jobs, log, checkpoint.

Expert guidance (``cfg.algo.guided``): every visited state is labelled with the shortest-path
planner's action (the planner is a function of the state, so labels are free, DAgger style);
the Q-network is first pretrained by behaviour cloning (cross-entropy with the Q-values as
logits) on planner demonstrations and then on states its own greedy policy visits, and during
DDQN fine-tuning a DQfD large-margin loss keeps the expert's action on top.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.checkpoint import GlobalRNGState, StopOnSignal
from torchrl.data import (
    Categorical,
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from sdqn_torchrl._io import atomic_savefig, atomic_torch_save, atomic_write, atomic_write_json
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import DuelingQNet, PaperQNet
from sdqn_torchrl.streams import stream_seed
from sdqn_torchrl.training.allocator import configure_allocator
from sdqn_torchrl.training.checkpointing import VerifiedCheckpoint, start_run_checkpointer
from sdqn_torchrl.training.collectors import (
    collector_kind,
    make_collector,
    policy_weights,
    push_every,
    push_weights,
)
from sdqn_torchrl.training.env_factory import make_env, make_eval_env, observation_channels
from sdqn_torchrl.training.exploration import BatchedEGreedyModule
from sdqn_torchrl.training.guided import (
    ExpertLabeller,
    agents_to_samples,
    behaviour_cloning_step,
    dagger_pretrain,
    make_bc_state,
    margin_loss,
)
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.precision import resolve_precision
from sdqn_torchrl.training.run_logger import RunLogger

__all__ = [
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

OBS = ("agents", "observation")
_GUIDED_STATS = ("dagger_exact", "dagger_set", "dagger_stay_rate", "teacher_stay_rate")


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


def _config_dict(cfg: Any) -> dict:
    if is_dataclass(cfg):
        return asdict(cfg)
    try:
        from omegaconf import OmegaConf

        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except Exception:  # pragma: no cover - plain objects
        return dict(vars(cfg))


def _plot_curve(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return
    # the paper plots against training episodes; a behaviour-cloning stage has none, so runs
    # with one are plotted against frames
    use_frames = any(r.get("bc_updates", 0) for r in rows)
    x = [r["frames"] if use_frames else r["episodes"] for r in rows]
    xlabel = "frames (env steps x warehouses)" if use_frames else "training episodes"
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(x, [r["completion_degree"] for r in rows], marker="o")
    ax[0].set_xlabel(xlabel)
    ax[0].set_ylabel("completion degree")
    ax[0].set_ylim(-0.02, 1.02)
    ax[1].plot(x, [r["action_length"] for r in rows], marker="o", color="tab:orange")
    ax[1].set_xlabel(xlabel)
    ax[1].set_ylabel("action length (finished jobs)")
    fig.suptitle("greedy evaluation on fresh jobs")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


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
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    configure_allocator(getattr(cfg, "allocator", "auto"))
    seed_everything(cfg.seed)
    device = torch.device(cfg.device)
    algo = cfg.algo
    if algo.frames_per_batch % cfg.env.num_envs:
        raise ValueError(
            f"algo.frames_per_batch ({algo.frames_per_batch}) must be a multiple of env.num_envs "
            f"({cfg.env.num_envs}): each batch holds whole env steps of every warehouse"
        )

    # training jobs: the "train" stream of seed (never a validation or test job)
    env = make_env(cfg, cfg.env.num_envs, seed=stream_seed("train", cfg.seed), device=device)
    eval_env = make_eval_env(cfg, device=device)
    layout = env.base_env.layout
    num_actions = cfg.env.num_actions
    net = build_qnet(cfg, observation_channels(cfg), num_actions, layout.shape).to(device)
    if getattr(algo, "init_from", None):  # warm start, e.g. from another fleet size's network
        from sdqn_torchrl.training.checkpointing import load_policy_weights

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
    flat_actor = make_qvalue_actor(net, num_actions, multi_agent=False)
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
    if algo.guided:
        modules.append(ExpertLabeller(layout, teacher=algo.teacher, seed=cfg.seed, device=device))
    # collection runs without autograd bookkeeping at all (the collector only disables grad)
    policy = InferencePolicy(*modules)

    loss_module, target_updater, optimizer = build_dqn_objective(algo, flat_actor)
    buffer = build_replay_buffer(algo, device)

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
    architecture = net.architecture()
    checkpoint = VerifiedCheckpoint(
        model=net,
        loss=loss_module,
        optimizer=optimizer,
        exploration=egreedy,
        run_state=run_state,
        architecture=architecture,
        rng=GlobalRNGState(),
        config={**_config_dict(cfg), "resolved_precision": precision},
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
    checkpointer = start_run_checkpointer(checkpoint, cfg, run_dir, architecture)
    logger = RunLogger(cfg.logger, run_dir, exp_name=str(cfg.experiment))

    def evaluate() -> dict:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            # validation jobs: eval.csv, keep-best and stopping BC decide on them (never test)
            metrics = evaluate_policy(
                eval_env,
                actor,
                seed=eval_env.job_stream[1],
                max_agent_actions=cfg.eval.max_agent_actions,
            )
        row = {
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "bc_updates": run_state["bc_updates"],
            "episodes": run_state["episodes"],
            "wall_clock": round(time.perf_counter() - started, 1),
            "bc_accuracy": run_state.get("bc_accuracy", math.nan),
            # guided: held-out agreement with the teacher and the network's stay rate (DAgger)
            **{k: run_state[k] for k in _GUIDED_STATS if k in run_state},
            **metrics.summary(),
        }
        return record_evaluation(row, run_state, run_dir, net, architecture, logger, on_eval)

    started = time.perf_counter() - run_state["wall_clock"]
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=algo.total_frames, initial=run_state["frames"], desc="frames", dynamic_ncols=True
        )

    with StopOnSignal() as stop:
        # ---- stage 0 (guided): behaviour cloning on planner-labelled states
        if run_state["phase"] == "bc":
            dagger_pretrain(
                cfg,
                env,
                actor,
                net,
                run_state,
                evaluate,
                stop,
                checkpointer,
                bar,
                started,
                log=lambda stats: logger.log_scalars(stats, step=run_state["frames"]),
                bc_state=bc_state,
            )
            if not stop.requested:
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
        remaining = algo.total_frames - run_state["frames"]
        if remaining > 0 and not stop.requested:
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
            for batches, batch in enumerate(collector, 1):
                frames = batch.numel()
                run_state["frames"] += frames
                run_state["episodes"] += int(batch.get(("next", "done")).sum())
                egreedy.step(frames)
                samples = agents_to_samples(batch, with_expert=algo.guided)
                buffer.extend(samples)
                if len(buffer) >= algo.batch_size:
                    for _ in range(algo.updates_per_batch):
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
                run_state["wall_clock"] = time.perf_counter() - started
                if run_state["frames"] % max(1, cfg.logger.log_every_frames) < frames:
                    stats = {
                        "train/loss": float(loss_td["loss"].detach())
                        if len(buffer) >= algo.batch_size
                        else math.nan,
                        "train/epsilon": float(egreedy.eps),
                        "train/reward": float(batch.get(("next", "agents", "reward")).mean()),
                        "train/collisions_per_step": float(
                            batch.get(("next", "agents", "collision")).float().mean()
                        ),
                        "train/fps": run_state["frames"] / max(run_state["wall_clock"], 1e-6),
                    }
                    logger.log_scalars(stats, step=run_state["frames"])
                if bar is not None:
                    bar.update(frames)
                    last = run_state["eval_rows"][-1] if run_state["eval_rows"] else {}
                    bar.set_postfix(
                        eps=f"{float(egreedy.eps):.2f}",
                        upd=run_state["updates"],
                        cd=f"{last.get('completion_degree', float('nan')):.2f}",
                    )
                if run_state["frames"] >= run_state["next_eval"]:
                    evaluate()
                    run_state["next_eval"] = run_state["frames"] + cfg.eval.every_frames
                checkpointer.save(run_state["frames"])
                if stop.requested or run_state["frames"] >= algo.total_frames:
                    break
            collector.shutdown()
        if not stop.requested and (
            not run_state["eval_rows"]
            or run_state["eval_rows"][-1]["frames"] != run_state["frames"]
        ):
            evaluate()
        run_state["wall_clock"] = time.perf_counter() - started
        checkpointer.save(run_state["frames"] + run_state["bc_updates"], force=True)
    if bar is not None:
        bar.close()
    logger.close()
    _plot_curve(run_state["eval_rows"], run_dir / "learning_curve.png")
    atomic_torch_save(
        {"state_dict": net.state_dict(), "architecture": architecture}, run_dir / "policy.pt"
    )
    final = dict(run_state["eval_rows"][-1]) if run_state["eval_rows"] else {}
    final.update(
        {
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "bc_updates": run_state["bc_updates"],
            "epsilon": float(egreedy.eps),
            "next_eval": run_state["next_eval"],
            "wall_clock": round(run_state["wall_clock"], 1),
            "interrupted": stop.requested,
            "precision": precision,
            "run_dir": str(run_dir),
        }
    )
    atomic_write_json(run_dir / "summary.json", final)
    return final


def sync_target(target_updater: Any) -> None:
    """Copy the online network's weights into the target network now (a hard update)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Updated already initialized")
        target_updater.init_()


def record_evaluation(
    row: dict,
    run_state: dict,
    run_dir: Path,
    net: nn.Module,
    architecture: dict,
    logger: RunLogger,
    on_eval: Callable[[dict], None] | None = None,
) -> dict:
    """Append an evaluation row: keep ``policy_best.pt``, log it, rewrite ``eval.csv``.

    "Best" ranks by completion degree, then by shorter action length (unfinished: last).
    """
    run_state["eval_rows"].append(row)
    length = row["action_length"]
    key = (row["completion_degree"], -length if length == length else -math.inf)
    if not run_state.get("best") or key > tuple(run_state["best"]):
        run_state["best"] = list(key)
        atomic_torch_save(
            {"state_dict": net.state_dict(), "architecture": architecture, "eval": row},
            run_dir / "policy_best.pt",
        )
    logger.log_scalars(
        {f"eval/{k}": v for k, v in row.items() if isinstance(v, (int, float))},
        step=run_state["frames"],
    )
    _write_eval(run_dir, run_state["eval_rows"])
    if on_eval is not None:
        on_eval(row)
    return row


def _write_eval(run_dir: Path, rows: list[dict]) -> None:
    with atomic_write(run_dir / "eval.csv", newline="") as f:
        # Union of the rows' keys (a run resumed by a newer version may log more columns), in
        # the newest row's order: rows restored from a checkpoint may come back key-sorted.
        fields = list(dict.fromkeys(k for row in reversed(rows) for k in row))
        writer = csv.DictWriter(f, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
