"""Schema of the learning algorithm (``conf/algo/*.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["AlgoConfig"]


@dataclass
class AlgoConfig:
    """The learning algorithm; fields of other algorithms are ignored.

    ``name``: ``ddqn`` (Double DQN + prioritized replay + target network), ``dueling_dqn``
    (the same with :class:`~sdqn_torchrl.modules.DuelingQNet`), ``ppo``, ``a2c``.
    ``guided``: behaviour-cloning pretraining from the shortest-path planner and expert
    transitions kept in replay with a DQfD margin loss (``algo=ddqn_guided``).
    """

    name: str = "ddqn"
    total_frames: int = 200_000  # env steps x parallel warehouses
    frames_per_batch: int = 128
    init_random_frames: int = 2_000
    buffer_size: int = 100_000
    batch_size: int = 64
    updates_per_batch: int = 2
    lr: float = 5e-4
    gamma: float = 0.95
    loss_function: str = "smooth_l1"
    prioritized: bool = True
    alpha: float = 0.6
    beta: float = 0.4
    target_update: str = "hard"  # or "soft"
    hard_update_interval: int = 300
    tau: float = 0.005
    eps_start: float = 1.0
    eps_end: float = 0.02
    eps_frames: int = 60_000
    max_grad_norm: float = 10.0
    # expert guidance (ddqn_guided)
    guided: bool = False
    demo_frames: int = 0  # expert env-steps x warehouses recorded for pretraining / replay
    bc_updates: int = 0
    bc_updates_per_round: int = 200  # updates between two DAgger collection rounds
    bc_lr: float = 1e-3
    bc_batch_size: int = 128
    margin_weight: float = 0.0  # DQfD large-margin loss on expert samples (0: off)
    margin: float = 0.8
    demo_batch_fraction: float = 0.25  # share of each batch drawn from the expert buffer
    # who labels the visited states (training/guided.py TEACHERS): "shortest_path" | "pibt"
    teacher: str = "shortest_path"
    # the shield the DAgger rollouts execute through: "none" | "stay" | "best_safe" | "pibt"
    dagger_shield: str = "none"
    dagger_epsilon: float = 0.05  # random actions in the learner's DAgger rollouts
    bc_stop_on_finish: bool = True  # hand over to DDQN once every evaluation job finishes
    # weights to start from: a policy file, or a run directory (its policy_best.pt when present,
    # else policy.pt), e.g. another fleet size's network. With bc_updates=0 and total_frames > 0
    # this is DDQN fine-tuning of that network: it is scored on the validation jobs first (the
    # frame-0 row of eval.csv), so keep-best (policy_best.pt) replaces it only by a better one
    init_from: str | None = None
    # DAgger on warehouses of several fleet sizes at once (one shared network), e.g. [1, 2, 4, 8];
    # each size gets an equal share of the agent-states (training/guided.py fleet_mix_envs).
    # Validation (eval.csv, keep-best) stays on env.num_agvs. []: env.num_agvs only
    fleet_mix: list[int] = field(default_factory=list)
    # policy-gradient baselines (ppo, a2c)
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.01
    critic_coef: float = 0.5
    gae_lambda: float = 0.95
    ppo_epochs: int = 4
    minibatch_size: int = 256
