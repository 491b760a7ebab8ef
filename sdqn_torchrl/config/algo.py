"""Schemas of the learning algorithms: one dataclass per ``conf/algo/*.yaml`` (BenchMARL style).

Each ``conf/algo/<name>.yaml`` starts from its schema (``defaults: [/schema/algo/<name>@_here_]``,
registered by :func:`~sdqn_torchrl.config.register_configs`), so a key of another algorithm
fails before anything runs: ``sdqn-train algo=ppo algo.margin=0.5`` stops with Hydra's
``Key 'margin' not in 'PPOConfig'`` (``full_key: algo.margin``). String choices are
:class:`~enum.StrEnum` types (OmegaConf 2.3 has no ``typing.Literal``): a value outside them
fails naming the allowed ones, and the members compare equal to their strings
(``cfg.algo.target_update == "hard"``). The Python side refuses a key of another algorithm
too:

>>> algo = PPOConfig()
>>> algo.clip_epsilon = 0.1
>>> algo.margin = 0.5
Traceback (most recent call last):
...
AttributeError: algo.margin is not a key of PPOConfig (algo=ppo); it is a key of algo=ddqn_guided
>>> DDQNConfig().name = "a2c"
Traceback (most recent call last):
...
ValueError: algo.name='a2c' is not a DDQNConfig name (one of ['ddqn', 'dueling_dqn']): use A2CConfig()
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

__all__ = [
    "ALGO_SCHEMAS",
    "AlgoConfig",
    "DDQNConfig",
    "GuidedDDQNConfig",
    "DuelingDQNConfig",
    "PolicyGradientConfig",
    "PPOConfig",
    "A2CConfig",
    "VDNConfig",
    "QMIXConfig",
    "IPPOConfig",
    "MAPPOConfig",
    "DQNName",
    "LossFunction",
    "TargetUpdate",
    "DaggerShield",
    "ShieldAction",
    "ShieldedTraining",
    "check_algo",
]


class DQNName(StrEnum):
    """``name`` of the DQN family: the network is ``DuelingQNet`` for ``dueling_dqn``."""

    ddqn = "ddqn"
    dueling_dqn = "dueling_dqn"


class PPOName(StrEnum):
    ppo = "ppo"


class A2CName(StrEnum):
    a2c = "a2c"


class VDNName(StrEnum):
    vdn = "vdn"


class QMIXName(StrEnum):
    qmix = "qmix"


class IPPOName(StrEnum):
    ippo = "ippo"


class MAPPOName(StrEnum):
    mappo = "mappo"


class LossFunction(StrEnum):
    """torchrl ``DQNLoss(loss_function=...)``."""

    smooth_l1 = "smooth_l1"
    l2 = "l2"
    l1 = "l1"


class TargetUpdate(StrEnum):
    """``hard``: copy every ``hard_update_interval`` updates; ``soft``: Polyak with ``tau``."""

    hard = "hard"
    soft = "soft"


class DaggerShield(StrEnum):
    """The shield the DAgger rollouts execute through (``none``: the learner's own actions)."""

    none = "none"
    stay = "stay"
    best_safe = "best_safe"
    pibt = "pibt"


class ShieldAction(StrEnum):
    """What a shielded run trains on as the action of a transition (``algo.shield_action``).

    ``executed``: the action the shield let happen (the filter's ``("agents",
    "executed_action")``). For the Q-learners (DDQN / IQL, VDN, QMIX) ``Q(s, a)`` is then the
    value of executing ``a``, and the TD target is ordinary Q-learning on the transitions the env
    really made. For PPO (``ppo``, ``ippo``, ``mappo``) the loss reads the executed action and,
    as its behaviour log-probability, ``log pi_old(executed | s)`` from the logits the actor
    wrote while collecting; the ratio ``pi(executed | s) / pi_old(executed | s)`` is 1 before
    the first update and clipped as usual, so PPO raises the probability of the moves the fleet
    really made in proportion to their advantage.
    ``proposal``: the policy's own choice (for PPO the sampled action and its log-probability:
    the shield is part of the env, the on-policy gradient of the shielded env); pair it with
    ``algo.override_penalty``, so that a proposal the shield changes is worth less.
    """

    executed = "executed"
    proposal = "proposal"


@dataclass
class AlgoConfig:
    """What every algorithm has: budget, batch size of collection, optimiser and discount.

    A subclass per algorithm adds its own keys. Setting a key no field names raises an
    :class:`AttributeError` naming the algorithm that has it.
    """

    total_frames: int = 200_000  # env steps x parallel warehouses
    frames_per_batch: int = 128
    lr: float = 5e-4
    gamma: float = 0.95
    max_grad_norm: float = 10.0

    def __setattr__(self, key: str, value: Any) -> None:
        if key not in {f.name for f in fields(self)}:
            owners = [n for n, s in ALGO_SCHEMAS.items() if key in {f.name for f in fields(s)}]
            where = (
                f"it is a key of algo={' / algo='.join(owners)}"
                if owners
                else "no algorithm has it"
            )
            raise AttributeError(
                f"algo.{key} is not a key of {type(self).__name__} "
                f"(algo={_option(type(self))}); {where}"
            )
        names = getattr(type(self), "__dataclass_fields__", {}).get("name")
        if key == "name" and names is not None and isinstance(names.default, StrEnum):
            allowed = [m.value for m in type(names.default)]
            if str(value) not in allowed:
                other = ALGO_SCHEMAS.get(str(value))
                hint = f": use {other.__name__}()" if other else ""
                raise ValueError(
                    f"algo.name={value!r} is not a {type(self).__name__} name "
                    f"(one of {allowed}){hint}"
                )
        super().__setattr__(key, value)


@dataclass
class ShieldedTraining:
    """The training shield and its reward terms: keys of DDQN, VDN, QMIX and PPO/IPPO/MAPPO.

    ``shield``: the training env executes every joint action through this shield (a
    :class:`~sdqn_torchrl.transforms.SafetyFilter` fallback, built by
    :func:`~sdqn_torchrl.training.env_factory.make_train_env`); ``pibt``: the CS-PIBT shield
    with the policy's ``("agents", "action_value")`` as each AGV's preference order (the
    Q-values of the Q-learners, the actor's logits for PPO) and ``eval.pibt_age_fallback``, so
    training jobs finish whatever the policy proposes; the explored (epsilon-greedy) or sampled
    (PPO) action is put first in the preference order. ``shield_action``: what the learner
    trains on (:class:`ShieldAction`). ``override_penalty``: reward minus this per agent-step
    the shield overrides. ``step_cost``: reward minus this per busy-AGV action (the paper's
    action length as a cost); 0: off.
    """

    shield: DaggerShield = DaggerShield.none
    shield_action: ShieldAction = ShieldAction.executed
    override_penalty: float = 0.0
    step_cost: float = 0.0


@dataclass
class DDQNConfig(ShieldedTraining, AlgoConfig):
    """``algo=ddqn``: Double DQN + prioritized replay + target network (the paper's "DQN").

    Shielded RL with :class:`ShieldedTraining`'s keys: the replay stores one sample per busy
    AGV-transition with the action of ``shield_action``.
    """

    name: DQNName = DQNName.ddqn
    init_random_frames: int = 2_000
    buffer_size: int = 100_000
    batch_size: int = 64
    updates_per_batch: int = 2
    loss_function: LossFunction = LossFunction.smooth_l1
    prioritized: bool = True
    alpha: float = 0.6
    beta: float = 0.4
    target_update: TargetUpdate = TargetUpdate.hard
    hard_update_interval: int = 300
    tau: float = 0.005
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_frames: int = 60_000
    # the training shield and its reward terms (shield, shield_action, override_penalty,
    # step_cost): ShieldedTraining
    # expert guidance: true only with algo=ddqn_guided (its keys; check_algo refuses it here)
    guided: bool = False
    # weights to start from: a policy file, or a run directory (its policy_best.pt when present,
    # else policy.pt), e.g. another fleet size's network. With total_frames > 0 (and, guided,
    # bc_updates=0) this is DDQN fine-tuning of that network: it is scored on the validation
    # jobs first (the frame-0 row of eval.csv), so keep-best replaces it only by a better one
    init_from: str | None = None


@dataclass
class GuidedDDQNConfig(DDQNConfig):
    """``algo=ddqn_guided``: behaviour cloning on planner-labelled states (demonstrations, then
    DAgger on the learner's own states), then DDQN with a DQfD large-margin loss."""

    guided: bool = True
    demo_frames: int = 0  # expert env-steps x warehouses recorded for pretraining / replay
    bc_updates: int = 0
    bc_updates_per_round: int = 200  # updates between two DAgger collection rounds
    bc_lr: float = 1e-3
    bc_batch_size: int = 128
    margin_weight: float = 0.0  # DQfD large-margin loss on expert samples (0: off)
    margin: float = 0.8
    # who labels the visited states: a name of training/guided.py's TEACHERS registry
    # ("shortest_path", "pibt", "token_passing", "token_passing_zones", or one registered there)
    teacher: str = "shortest_path"
    dagger_shield: DaggerShield = DaggerShield.none
    dagger_epsilon: float = 0.05  # random actions in the learner's DAgger rollouts
    bc_stop_on_finish: bool = True  # hand over to DDQN once every evaluation job finishes
    # DAgger on warehouses of several fleet sizes at once (one shared network), e.g. [1, 2, 4, 8];
    # each size gets an equal share of the agent-states (training/guided.py fleet_mix_envs).
    # Validation (eval.csv, keep-best) stays on env.num_agvs. []: env.num_agvs only
    fleet_mix: list[int] = field(default_factory=list)


@dataclass
class DuelingDQNConfig(DDQNConfig):
    """``algo=dueling_dqn``: the ddqn stack with :class:`~sdqn_torchrl.modules.DuelingQNet`."""

    name: DQNName = DQNName.dueling_dqn


@dataclass
class PolicyGradientConfig(AlgoConfig):
    """The keys PPO and A2C share (torchrl GAE, actor and critic on the paper's trunk)."""

    frames_per_batch: int = 2_048
    lr: float = 3e-4
    gae_lambda: float = 0.95
    entropy_coef: float = 0.01
    critic_coef: float = 0.5


@dataclass
class PPOConfig(ShieldedTraining, PolicyGradientConfig):
    """``algo=ppo``: torchrl ``ClipPPOLoss``, ``ppo_epochs`` passes of shuffled minibatches.

    Shielded training with :class:`ShieldedTraining`'s keys (also IPPO's and MAPPO's): the
    actor's logits are the PIBT shield's preferences, and ``shield_action`` decides which action
    and log-probability the loss reads (:class:`ShieldAction`).
    """

    name: PPOName = PPOName.ppo
    clip_epsilon: float = 0.2
    ppo_epochs: int = 4
    minibatch_size: int = 256


@dataclass
class A2CConfig(PolicyGradientConfig):
    """``algo=a2c``: torchrl ``A2CLoss``, one update on each whole batch."""

    name: A2CName = A2CName.a2c
    frames_per_batch: int = 512


@dataclass
class VDNConfig(ShieldedTraining, AlgoConfig):
    """``algo=vdn``: value decomposition (torchrl ``VDNMixer`` + ``QMixerLoss``).

    One Q-network shared by all AGVs; the team's value is the sum of the AGVs' chosen values,
    trained with DQN on the team reward (the sum of the AGVs' rewards) until the warehouse's
    episode ends. The replay holds whole-warehouse transitions (every AGV's planes), so
    ``buffer_size`` counts ``num_agvs`` times the planes of a DDQN sample.

    Shielded training with :class:`ShieldedTraining`'s keys (also QMIX's): the Q-values are the
    PIBT shield's preferences and every AGV's action in a replay sample is the one of
    ``shield_action`` (:class:`ShieldAction`), so the team target is attached to the joint
    action that produced the next state.
    """

    name: VDNName = VDNName.vdn
    init_random_frames: int = 2_000
    buffer_size: int = 20_000
    batch_size: int = 32
    updates_per_batch: int = 2
    loss_function: LossFunction = LossFunction.smooth_l1
    target_update: TargetUpdate = TargetUpdate.hard
    hard_update_interval: int = 300
    tau: float = 0.005
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_frames: int = 60_000


@dataclass
class QMIXConfig(VDNConfig):
    """``algo=qmix``: monotonic mixing on the global state (torchrl ``QMixer`` + ``QMixerLoss``).

    VDN's keys and loop; the sum is replaced by torchrl's ``QMixer``, whose hypernetwork reads
    the warehouse's global state (:mod:`sdqn_torchrl.training.global_state`) and has
    ``mixing_embed_dim`` hidden units. The replay also holds the state (``3 * num_agvs + 1``
    boolean planes per warehouse-step, twice: now and next).
    """

    name: QMIXName = QMIXName.qmix
    mixing_embed_dim: int = 32


@dataclass
class IPPOConfig(PPOConfig):
    """``algo=ippo``: independent PPO (``ClipPPOLoss`` + GAE), a decentralised critic.

    PPO's keys and loop: one actor and one critic shared by all AGVs, the critic sees each AGV's
    own planes only, as ``algo=ppo`` does; the name marks it as the multi-agent baseline MAPPO
    differs from by its critic alone.
    """

    name: IPPOName = IPPOName.ippo


@dataclass
class MAPPOConfig(PPOConfig):
    """``algo=mappo``: PPO with a centralised critic (``ClipPPOLoss`` + GAE).

    IPPO's keys and loop, with a critic that sees, for each AGV, its own planes and the
    warehouse's global state (:mod:`sdqn_torchrl.training.global_state`) stacked as channels;
    the actor stays decentralised (each AGV's own planes), so the trained policy runs as IPPO's.
    """

    name: MAPPOName = MAPPOName.mappo


#: ``conf/algo/<option>.yaml`` -> its schema (registered as ``schema/algo/<option>``)
ALGO_SCHEMAS: dict[str, type[AlgoConfig]] = {
    "ddqn": DDQNConfig,
    "ddqn_guided": GuidedDDQNConfig,
    "dueling_dqn": DuelingDQNConfig,
    "ppo": PPOConfig,
    "a2c": A2CConfig,
    "vdn": VDNConfig,
    "qmix": QMIXConfig,
    "ippo": IPPOConfig,
    "mappo": MAPPOConfig,
}


def _option(schema: type) -> str:
    return next((n for n, s in ALGO_SCHEMAS.items() if s is schema), schema.__name__)


def check_algo(algo: Any) -> None:
    """Refuse what the schemas cannot express: ``guided=true`` outside ``algo=ddqn_guided``.

    ``algo`` is a schema instance or Hydra's node of one.

    >>> check_algo(GuidedDDQNConfig())
    >>> check_algo(DDQNConfig(guided=True))
    Traceback (most recent call last):
    ...
    ValueError: algo.guided=true needs the guided keys: use algo=ddqn_guided (not algo=ddqn)
    """
    schema = type(algo)
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(algo, DictConfig):
            schema = OmegaConf.get_type(algo)
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        pass
    if getattr(algo, "guided", False) and not issubclass(schema, GuidedDDQNConfig):
        raise ValueError(
            "algo.guided=true needs the guided keys: use algo=ddqn_guided "
            f"(not algo={_option(schema)})"
        )
