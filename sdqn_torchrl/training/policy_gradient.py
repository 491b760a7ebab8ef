"""PPO and advantage actor-critic on TorchRL: the paper's "DQN Alternatives", IPPO and MAPPO.

The whole loop is :func:`train_policy_gradient`, on the same skeleton as
:func:`~sdqn_torchrl.training.train_dqn` (:class:`~sdqn_torchrl.training.loop.TrainingRun`):
the same env (``CollisionAllowance`` + ``DistanceShaping`` + ``BinaryMapEncoder``), the same
binary planes and the paper's network topology for the actor (:class:`PaperActorNet`, logits)
and the critic (:class:`PaperValueNet`). One actor and one critic are shared by all AGVs.

The critic decides the multi-agent flavour; the actor is the same decentralised one for all
(each AGV acts on its own planes, so the trained policy runs, converts and exports as PPO's):

* ``algo=ppo``, ``algo=ippo`` (independent PPO), ``algo=a2c``: a decentralised critic, each
  AGV's value from its own planes.
* ``algo=mappo``: a centralised critic (:class:`CentralisedCritic`), each AGV's value from its
  own planes and the warehouse's global state
  (:func:`~sdqn_torchrl.training.global_state.warehouse_state`) stacked as channels: the
  agent-specific global state, which tells the critic both the whole map and which AGV it
  values. The state is rendered from the collected batch (:func:`add_agent_state`), so the env
  and the evaluation stay the same as PPO's.

The actor is the repository's :class:`PaperActorNet` rather than torchrl's
``MultiAgentConvNet``: with shared parameters the two compute the same thing, and the paper's
topology is what the evaluation, SNN conversion and export stages load from ``policy.pt``.

Per batch: the :class:`~torchrl.collectors.Collector` returns ``[N, T]`` (warehouses x steps);
:class:`~torchrl.objectives.value.GAE` runs over the time dimension with the per-agent
``("agents", "reward" | "done" | "terminated")`` keys, so a leg end (goal reached) is terminal for
that agent exactly as in the DQN targets, a collision-limit end is terminal for all, and a
``max_steps`` truncation bootstraps. Then every AGV-transition becomes one sample (idle agents,
phase 3, are dropped, as in DQN) and :class:`~torchrl.objectives.ClipPPOLoss` is optimised for
``ppo_epochs`` epochs of minibatches, or :class:`~torchrl.objectives.A2CLoss` once on the batch.

Shielded training (PPO, IPPO, MAPPO: ``algo.shield``, ``algo.shield_action``,
``algo.step_cost``, ``algo.override_penalty``, :class:`~sdqn_torchrl.config.algo.
ShieldedTraining`) uses DDQN's plumbing: the env of
:func:`~sdqn_torchrl.training.env_factory.make_train_env`, and a collection policy that writes
the actor's logits as ``("agents", "action_value")``, the PIBT shield's preference order, with
the sampled action first (:func:`shielded_collection_policy`). With ``shield_action=executed``
(default) the loss reads the executed action and ``log pi_old(executed | s)`` from the
collection-time logits (:func:`train_on_executed`); with ``proposal`` the sampled action and its
log-probability (the shield is part of the env). The validation evaluation runs the greedy actor
with its logits as the action values, as ``sdqn-eval`` loads a ``policy.pt`` (so an evaluation
shield ranks the moves by the logits too).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torch.distributions import Categorical
from torchrl.checkpoint import GlobalRNGState
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE

from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.modules import PaperActorNet, PaperValueNet
from sdqn_torchrl.streams import stream_seed
from sdqn_torchrl.training.checkpointing import VerifiedCheckpoint
from sdqn_torchrl.training.dqn_setup import make_qvalue_actor
from sdqn_torchrl.training.env_factory import (
    make_eval_env,
    make_train_env,
    observation_channels,
    replay_action_key,
    training_shield,
)
from sdqn_torchrl.training.exploration import ChosenActionFirst
from sdqn_torchrl.training.global_state import STATE, add_global_state, state_channels
from sdqn_torchrl.training.loop import TrainingRun, check_batch, config_dict

__all__ = [
    "PPO_NAMES",
    "CentralisedCritic",
    "add_agent_state",
    "make_actor_critic",
    "make_pg_loss",
    "make_gae",
    "agent_samples",
    "shielded_collection_policy",
    "train_on_executed",
    "train_policy_gradient",
]

OBS = ("agents", "observation")
ACTION = ("agents", "action")
LOGITS = ("agents", "logits")
ACTION_VALUE = ("agents", "action_value")  # a shield's preference order (SafetyFilter)
LOG_PROB = ("agents", "action_log_prob")  # torchrl 0.15 naming (composite_lp_aggregate off)
VALUE = ("agents", "state_value")
ADVANTAGE = ("agents", "advantage")
VALUE_TARGET = ("agents", "value_target")
AGENT_STATE = ("agents", STATE)  # the warehouse's state, seen from each AGV (MAPPO's critic)
#: the ``algo.name`` values trained with ``ClipPPOLoss``
PPO_NAMES = ("ppo", "ippo", "mappo")
_AGENT_KEYS = {
    "reward": ("agents", "reward"),
    "done": ("agents", "done"),
    "terminated": ("agents", "terminated"),
}


class CentralisedCritic(nn.Module):
    """MAPPO's critic: a value network over an AGV's own planes and the global state, stacked.

    ``forward(observation [*B, C, H, W], state [*B, S, H, W]) -> [*B, 1]`` with any leading dims
    (``[N, T, A]`` in GAE, ``[M]`` in a minibatch); ``value_net`` takes ``C + S`` channels.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules import PaperValueNet
        >>> critic = CentralisedCritic(PaperValueNet(5 + 7, (16, 16)))
        >>> obs = torch.zeros(3, 2, 5, 16, 16, dtype=torch.bool)
        >>> critic(obs, torch.zeros(3, 2, 7, 16, 16, dtype=torch.bool)).shape
        torch.Size([3, 2, 1])
    """

    def __init__(self, value_net: nn.Module) -> None:
        super().__init__()
        self.value_net = value_net

    def forward(self, observation: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.value_net(torch.cat([observation, state.to(observation.dtype)], dim=-3))

    def architecture(self) -> dict:
        """The value network's, marked centralised (a resumed run must match it)."""
        return {**self.value_net.architecture(), "class": type(self).__name__}


def add_agent_state(batch: TensorDictBase) -> TensorDictBase:
    """Give every AGV the warehouse's global state: ``("agents", "state")``, now and next.

    Renders :func:`~sdqn_torchrl.training.global_state.add_global_state` into ``batch`` (in
    place) and shows it to each AGV as an expanded view ``[*B, A, S, H, W]`` (no copy until
    :func:`agent_samples` flattens the agents), what :class:`CentralisedCritic` reads.

    Examples:
        >>> from sdqn_torchrl.config import TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> cfg = TrainConfig()
        >>> cfg.env.num_agvs = 2
        >>> batch = add_agent_state(make_env(cfg, batch_size=3, seed=0).rollout(4))
        >>> batch["agents", "state"].shape, batch["next", "agents", "state"].shape
        (torch.Size([3, 4, 2, 7, 16, 16]), torch.Size([3, 4, 2, 7, 16, 16]))
    """
    add_global_state(batch)
    for td in (batch, batch.get("next")):
        state = td.get(STATE)
        agents = td.get("agents")
        per_agent = state.unsqueeze(-4).expand(*agents.batch_size, *state.shape[-3:])
        agents.set(STATE, per_agent)
    return batch


def make_actor_critic(
    cfg: Any, action_spec, grid_shape, device: str | torch.device = "cpu"
) -> tuple[ProbabilisticActor, ValueOperator]:
    """The shared actor (``Categorical`` over :class:`PaperActorNet` logits) and critic.

    The actor reads ``("agents", "observation")`` ``[*B, A, C, H, W]`` and writes
    ``("agents", "logits" | "action" | "action_log_prob")``; the critic writes
    ``("agents", "state_value")`` ``[*B, A, 1]``, from the AGV's own planes, or with
    ``algo.name == "mappo"`` (:class:`CentralisedCritic`) from them and ``("agents", "state")``
    (:func:`add_agent_state`). Both nets use ``cfg.model.init`` for the trunk;
    the actor's last layer is then scaled by 0.01 so the untrained policy is close to uniform
    (standard PPO practice: a Kaiming-initialised head starts from a near-deterministic policy).

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig`.
        action_spec: the env's ``full_action_spec_unbatched``.
        grid_shape: ``(H, W)`` of the layout.
        device: where the networks live.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.config import TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> env = make_env(TrainConfig(), batch_size=2, seed=0)
        >>> actor, critic = make_actor_critic(TrainConfig(), env.full_action_spec_unbatched, (16, 16))
        >>> td = critic(actor(env.reset()))
        >>> td["agents", "action"].shape, td["agents", "state_value"].shape
        (torch.Size([2, 1]), torch.Size([2, 1, 1]))
    """
    in_channels = observation_channels(cfg)
    actor_net = PaperActorNet(
        in_channels,
        cfg.env.num_actions,
        grid_shape,
        bias=cfg.model.bias,
        init=cfg.model.init,
    )
    with torch.no_grad():
        actor_net.net[-2].weight.mul_(0.01)
        if actor_net.net[-2].bias is not None:
            actor_net.net[-2].bias.zero_()
    centralised = str(cfg.algo.name) == "mappo"
    critic_channels = in_channels + (state_channels(cfg.env.num_agvs) if centralised else 0)
    value_net = PaperValueNet(critic_channels, grid_shape, bias=cfg.model.bias)
    if cfg.model.init == "default":  # PaperValueNet always starts from Kaiming; honour the config
        for layer in value_net.modules():
            if isinstance(layer, nn.Conv2d):
                layer.reset_parameters()
    actor_net, value_net = actor_net.to(device), value_net.to(device)
    if torch.device(device).type == "cpu":
        actor_net.channels_last_()
        value_net.channels_last_()
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[OBS], out_keys=[LOGITS]),
        in_keys={"logits": LOGITS},
        out_keys=[ACTION],
        spec=action_spec,
        distribution_class=Categorical,
        return_log_prob=True,
        log_prob_key=LOG_PROB,
    )
    if centralised:
        critic = ValueOperator(
            CentralisedCritic(value_net), in_keys=[OBS, AGENT_STATE], out_keys=[VALUE]
        )
    else:
        critic = ValueOperator(value_net, in_keys=[OBS], out_keys=[VALUE])
    return actor, critic


def make_pg_loss(cfg: Any, actor: ProbabilisticActor, critic: ValueOperator) -> LossModule:
    """``ClipPPOLoss`` (``algo.name`` in :data:`PPO_NAMES`) or ``A2CLoss`` (``"a2c"``) on the
    agent keys."""
    algo = cfg.algo
    common = dict(
        entropy_coeff=float(algo.entropy_coef),
        critic_coeff=float(algo.critic_coef),
        loss_critic_type="l2",
    )
    if algo.name in PPO_NAMES:
        # advantages are standardised per minibatch: the shaped rewards are small and sparse
        loss = ClipPPOLoss(
            actor, critic, clip_epsilon=float(algo.clip_epsilon), normalize_advantage=True, **common
        )
    elif algo.name == "a2c":
        loss = A2CLoss(actor, critic, **common)
    else:
        raise ValueError(
            f"train_policy_gradient handles algo.name ppo, ippo, mappo or a2c, got {algo.name!r}"
        )
    loss.set_keys(
        action=ACTION,
        sample_log_prob=LOG_PROB,
        value=VALUE,
        advantage=ADVANTAGE,
        value_target=VALUE_TARGET,
        **_AGENT_KEYS,
    )
    return loss


def make_gae(cfg: Any, critic: ValueOperator | None) -> GAE:
    """:class:`~torchrl.objectives.value.GAE` over the time dim of ``[N, T]`` collector batches.

    Reads ``("next", "agents", "reward" | "done" | "terminated")`` ``[N, T, A, 1]`` and writes
    ``("agents", "advantage" | "value_target")``: an agent's leg end (goal reached) stops both the
    bootstrap and the lambda-recursion for that agent only; a root truncation (``max_steps``) sets
    ``("agents", "done")`` but not ``"terminated"``, so it bootstraps from the next state's value.
    ``critic=None``: the values must already be in the batch (``("agents", "state_value")`` and
    ``("next", "agents", "state_value")``).

    Examples:
        >>> from sdqn_torchrl.config import PPOConfig, TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> cfg = TrainConfig(algo=PPOConfig())
        >>> env = make_env(cfg, batch_size=2, seed=0)
        >>> actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
        >>> batch = env.rollout(4, actor, break_when_any_done=False)  # [2, 4]
        >>> make_gae(cfg, critic)(batch)["agents", "advantage"].shape
        torch.Size([2, 4, 1, 1])
    """
    gae = GAE(
        gamma=float(cfg.algo.gamma),
        lmbda=float(cfg.algo.gae_lambda),
        value_network=critic,
        average_gae=False,
        deactivate_vmap=True,  # the conv net flattens any leading dims itself
    )
    gae.set_keys(advantage=ADVANTAGE, value_target=VALUE_TARGET, value=VALUE, **_AGENT_KEYS)
    return gae


def shielded_collection_policy(actor: ProbabilisticActor, shield: str) -> TensorDictModuleBase:
    """The collection policy of a shielded run: ``actor``, then its logits copied to
    ``("agents", "action_value")`` (the preference order of a ``pibt`` or ``best_safe``
    shield), with the sampled action moved to the top for ``pibt``
    (:class:`~sdqn_torchrl.training.exploration.ChosenActionFirst`: the shield executes the
    sampled action when it is safe). ``shield="none"``: ``actor`` itself. The logits stay as
    they were (the log-probabilities of :func:`train_on_executed` are read from them).

    Examples:
        >>> from sdqn_torchrl.config import PPOConfig, TrainConfig
        >>> from sdqn_torchrl.training import make_env
        >>> cfg = TrainConfig(algo=PPOConfig())
        >>> env = make_env(cfg, batch_size=2, seed=0)
        >>> actor, _ = make_actor_critic(cfg, env.full_action_spec_unbatched, (16, 16))
        >>> td = shielded_collection_policy(actor, "pibt")(env.reset())
        >>> bool((td["agents", "action_value"].argmax(-1) == td["agents", "action"]).all())
        True
    """
    if shield == "none":
        return actor
    modules: list[TensorDictModuleBase] = [
        actor,
        TensorDictModule(torch.clone, in_keys=[LOGITS], out_keys=[ACTION_VALUE]),
    ]
    if shield == "pibt":
        modules.append(ChosenActionFirst(action_key=ACTION, action_value_key=ACTION_VALUE))
    return TensorDictSequential(*modules)


def train_on_executed(batch: TensorDictBase, executed_key: NestedKey) -> TensorDictBase:
    """``algo.shield_action=executed`` for PPO: the batch's action becomes the executed one.

    Replaces ``("agents", "action")`` by the shield's executed action (``("next",
    executed_key)``) and ``("agents", "action_log_prob")`` by its log-probability under the
    collecting policy, ``log softmax(logits)[executed]`` of the logits the actor wrote at that
    step, so ``ClipPPOLoss``'s ratio ``pi(executed | s) / pi_old(executed | s)`` compares the
    same action (1 before the first update). In place; returns ``batch``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> logits = torch.log(torch.tensor([[[0.5, 0.25, 0.25]]]))
        >>> batch = TensorDict({
        ...     "agents": {"action": torch.tensor([[0]]), "logits": logits,
        ...                "action_log_prob": torch.log(torch.tensor([[0.5]]))},
        ...     "next": {"agents": {"executed_action": torch.tensor([[2]])}}}, [1])
        >>> out = train_on_executed(batch, ("agents", "executed_action"))
        >>> out["agents", "action"], out["agents", "action_log_prob"].exp()
        (tensor([[2]]), tensor([[0.2500]]))
    """
    executed = batch.get("next").get(executed_key, None)
    if executed is None:
        raise KeyError(
            f"train_on_executed: no ('next', {executed_key!r}) in the batch: the training env "
            "needs a SafetyFilter with executed_action_key set (make_train_env does it)."
        )
    log_prob = batch.get(LOG_PROB)
    old = Categorical(logits=batch.get(LOGITS)).log_prob(executed)
    batch.set(ACTION, executed.to(batch.get(ACTION).dtype))
    batch.set(LOG_PROB, old.to(log_prob.dtype).reshape(log_prob.shape))
    return batch


def agent_samples(batch: TensorDictBase) -> TensorDict:
    """One sample per AGV-transition: flatten ``[*B, A]`` of the ``agents`` group, drop idle agents.

    The keys stay nested under ``"agents"`` (``observation``, ``action``, ``action_log_prob``,
    ``advantage``, ``value_target``, ...), so the same actor and critic modules that act in the
    env read them; the output's batch is ``[M]``. Idle agents (phase 3) have no task left: their
    transitions carry no learning signal and are not trained on (as in DQN).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> agents = TensorDict(
        ...     {"phase": torch.tensor([[[0], [3]]]), "action": torch.tensor([[1, 2]])}, [1, 2]
        ... )
        >>> agent_samples(TensorDict({"agents": agents}, [1]))["agents", "action"]
        tensor([1])
    """
    # the state's own flags of the previous step are no training input: keep the samples lean
    # (nor a shield's preference order, a copy of the logits)
    agents = batch.get("agents").exclude("collision", "goal_reached", "action_value")
    flat = agents.reshape(-1)
    keep = flat.get("phase").reshape(-1) != PHASE_IDLE
    flat = flat[keep]
    return TensorDict({"agents": flat}, batch_size=flat.batch_size)


def train_policy_gradient(
    cfg: Any, run_dir: str | Path, on_eval: Callable[[dict], None] | None = None
) -> dict:
    """Train a PPO, IPPO, MAPPO or A2C agent (``cfg.algo.name``) on the RMFS env of ``cfg``.

    Writes to ``run_dir`` what :func:`~sdqn_torchrl.training.train_dqn` writes: ``checkpoints/``
    (rotated, plus one on SIGINT/SIGTERM and at the end), ``eval.csv``, ``learning_curve.png``,
    the logger's files, ``config.json``, ``policy.pt`` (actor weights and architecture; the greedy
    policy is the argmax of its logits), ``policy_best.pt`` and ``summary.json``.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.TrainConfig` (or Hydra's DictConfig of it) with
            ``algo.name`` ``"ppo"``, ``"ippo"``, ``"mappo"`` or ``"a2c"``.
        run_dir: output directory.
        on_eval: callback receiving each evaluation row.

    Returns:
        The last evaluation row plus counters (frames, updates, wall-clock seconds) and the last
        batch's losses (``loss_objective``, ``loss_critic``, ``loss_entropy``).

    Examples:
        >>> import tempfile
        >>> from sdqn_torchrl.config import A2CConfig, TrainConfig
        >>> algo = A2CConfig(total_frames=32, frames_per_batch=32)
        >>> cfg = TrainConfig(algo=algo, progress=False)
        >>> cfg.env.num_envs, cfg.eval.jobs, cfg.eval.max_steps = 4, 1, 10
        >>> summary = train_policy_gradient(cfg, tempfile.mkdtemp())
        >>> summary["frames"], summary["updates"]
        (32, 1)
    """
    algo = cfg.algo
    run_state: dict[str, Any] = {
        "frames": 0,
        "updates": 0,
        "episodes": 0,
        "wall_clock": 0.0,
        "eval_rows": [],
        "next_eval": 0,
        "losses": {},
    }
    run = TrainingRun(cfg, run_dir, run_state, on_eval)  # the shared skeleton (loop.py)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    check_batch(cfg)
    if algo.name in PPO_NAMES and (algo.ppo_epochs < 1 or algo.minibatch_size < 1):
        raise ValueError(
            f"PPO needs algo.ppo_epochs >= 1 and algo.minibatch_size >= 1, got "
            f"{algo.ppo_epochs} and {algo.minibatch_size}"
        )

    # the training shield and reward terms of algo (A2C's schema has none): make_train_env
    env = make_train_env(cfg, cfg.env.num_envs, seed=stream_seed("train", cfg.seed), device=device)
    layout = env.base_env.layout
    actor, critic = make_actor_critic(cfg, env.full_action_spec_unbatched, layout.shape, device)
    actor_net, value_net = actor.module[0].module, critic.module
    centralised = isinstance(value_net, CentralisedCritic)
    loss_module = make_pg_loss(cfg, actor, critic)
    gae = make_gae(cfg, critic)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=algo.lr)
    # PPO's minibatches: every sample of the batch once per epoch, in a fresh random order
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(algo.frames_per_batch * cfg.env.num_agvs, device=device),
        sampler=SamplerWithoutReplacement(),
        batch_size=getattr(algo, "minibatch_size", None),  # A2C's schema has none
    )
    loss_names = ("loss_objective", "loss_critic", "loss_entropy")

    policy_architecture = actor_net.architecture()
    # the algorithm and the critic are part of what a resumed run must match
    architecture = {
        **policy_architecture,
        "algo": str(algo.name),
        "critic": value_net.architecture()["class"],
    }
    checkpoint = VerifiedCheckpoint(
        model=actor_net,
        critic=value_net,
        loss=loss_module,
        optimizer=optimizer,
        run_state=run_state,
        architecture=architecture,
        rng=GlobalRNGState(),
        config=config_dict(cfg),
    )
    run.start(checkpoint, architecture, eval_env=make_eval_env(cfg, device=device))

    shield = training_shield(algo)
    replay_action = replay_action_key(algo)
    # the greedy policy: the argmax of the logits, with the logits as the action values (what
    # an evaluation shield ranks the moves by), as sdqn-eval runs policy.pt
    greedy = make_qvalue_actor(actor_net, cfg.env.num_actions)

    def evaluate() -> dict:
        return run.evaluate(greedy, actor_net, policy_architecture)

    def update(samples: TensorDict) -> dict[str, float]:
        """PPO: epochs x shuffled minibatches; A2C: one step on the whole batch."""
        if algo.name in PPO_NAMES:
            buffer.empty()  # on-policy: only this batch's samples
            buffer.extend(samples)
            steps = algo.ppo_epochs * math.ceil(len(samples) / algo.minibatch_size)
            minibatches = (buffer.sample() for _ in range(steps))
        else:
            minibatches = iter([samples])
        totals: dict[str, float] = {}
        count = 0
        for minibatch in minibatches:
            loss_td = loss_module(minibatch)
            loss = sum(loss_td[name] for name in loss_names if name in loss_td.keys())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = nn.utils.clip_grad_norm_(loss_module.parameters(), algo.max_grad_norm)
            optimizer.step()
            run_state["updates"] += 1
            count += 1
            logged = {k: loss_td.get(k, None) for k in (*loss_names, "entropy", "kl_approx")}
            logged = {k: float(v.detach()) for k, v in logged.items() if v is not None}
            logged["grad_norm"] = float(grad_norm)
            for k, v in logged.items():
                totals[k] = totals.get(k, 0.0) + v
        return {k: v / max(count, 1) for k, v in totals.items()}

    with run:
        if algo.total_frames > run_state["frames"]:
            collector = Collector(
                env,
                shielded_collection_policy(actor, shield),
                frames_per_batch=algo.frames_per_batch,
                total_frames=-1,
                device=device,
                exploration_type=ExplorationType.RANDOM,
                auto_register_policy_transforms=False,
            )
            collector.set_seed(cfg.seed + run_state["updates"])
            for batch in collector:
                frames = batch.numel()
                run_state["frames"] += frames
                run_state["episodes"] += int(batch.get(("next", "done")).sum())
                if replay_action is not None:
                    train_on_executed(batch, replay_action)
                if centralised:
                    add_agent_state(batch)  # what the centralised critic reads, now and next
                with torch.no_grad():
                    gae(batch)  # over the time dim of [N, T]; writes advantage, value_target
                samples = agent_samples(batch)
                if len(samples):
                    run_state["losses"] = update(samples)
                collector.update_policy_weights_()
                losses = run_state["losses"]
                postfix = {
                    "upd": run_state["updates"],
                    "ent": f"{losses.get('entropy', float('nan')):.2f}",
                }
                scalars = {f"train/{k}": v for k, v in losses.items()}
                if run.end_of_batch(frames, batch, lambda s=scalars: s, postfix, evaluate):
                    break
            collector.shutdown()
        run.finish(evaluate, final_step=run_state["frames"])
    return run.close(
        actor_net,
        policy_architecture,
        {
            "algo": str(algo.name),
            "frames": run_state["frames"],
            "updates": run_state["updates"],
            "wall_clock": round(run_state["wall_clock"], 1),
            **{k: run_state["losses"].get(k, math.nan) for k in loss_names},
            "interrupted": run.stop.requested,
            "run_dir": str(run.run_dir),
        },
    )
