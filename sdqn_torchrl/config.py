"""Dataclass schemas of the Hydra configuration, mirrored 1:1 by the YAML groups in ``conf/``
(``sdqn_torchrl/conf`` in the package; the repository's top-level ``conf/`` links to it).

Registered in Hydra's ``ConfigStore`` as ``base_config`` (the schema ``conf/config.yaml`` starts
from), so a wrong key or a wrong type fails with Hydra's message before anything runs. The
library functions take these dataclasses (or any object with the same attributes), so they can
be called without Hydra.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "EnvConfig",
    "CollisionConfig",
    "ShapingConfig",
    "EncoderConfig",
    "ModelConfig",
    "AlgoConfig",
    "EvalConfig",
    "LoggerConfig",
    "CollectorConfig",
    "CollectConfig",
    "DistillConfig",
    "ConvertConfig",
    "ExportConfig",
    "RolloutConfig",
    "TrainConfig",
    "ReportConfig",
    "ArchiveConfig",
    "register_configs",
]


@dataclass
class EnvConfig:
    """The warehouse (:class:`~sdqn_torchrl.envs.RMFSEnv`)."""

    layout: str = "paper"
    num_agvs: int = 1
    num_envs: int = 16  # parallel warehouses collected from
    max_steps: int = 18_000
    num_actions: int = 5  # 4: no "stay" (the paper's single-AGV setting)
    goal_reward: float = 1.0
    collision_reward: float = -1.0
    station_assignment: str = "random"
    # mask moves that strand a loaded AGV (its target unreachable): our extension of the paper
    mask_stranding: bool = True


@dataclass
class CollisionConfig:
    """Collision-allowing exploration (:class:`~sdqn_torchrl.transforms.CollisionAllowance`)."""

    limit: int = 40  # the paper's CL
    penalty: float | None = None


@dataclass
class StallConfig:
    """Training-time truncation of episodes without progress (:class:`~sdqn_torchrl.transforms.StallLimit`)."""

    steps: int = 0  # steps without any leg target reached before truncation; 0 = off (paper)


@dataclass
class ShapingConfig:
    """Distance shaping (:class:`~sdqn_torchrl.transforms.DistanceShaping`), the paper's eq. 2."""

    enabled: bool = True
    revisit: float = -0.5
    closer: float = 0.1
    same: float = -0.1
    farther: float = -0.2
    distance: str = "manhattan"  # or "path": the layout's true shortest-path length


@dataclass
class EncoderConfig:
    """The binary state planes (:class:`~sdqn_torchrl.transforms.BinaryMapEncoder`)."""

    channels: list[str] = field(
        default_factory=lambda: ["position", "last_position", "target", "loaded", "others"]
    )
    pod_map: bool = False  # extra plane with the pods on their spots (off in the paper)
    # fleet planes (off in the paper; BinaryMapEncoder.FLEET_CHANNELS), appended after pod_map
    others_loaded: bool = False  # cells of the other loaded AGVs
    others_targets: bool = False  # targets of the other busy AGVs
    higher_priority: bool = False  # other busy AGVs with more steps since their last goal


@dataclass
class ModelConfig:
    """The network: ``paper_qnet`` (Table I) or ``dueling_qnet``."""

    name: str = "paper_qnet"
    bias: bool = True
    init: str = "kaiming"  # "default": PyTorch's init (the sparse-input trap, see PaperQNet)
    # stages (sdqn-eval, sdqn-rollout, ...) may load a network trained on another grid: the
    # paper network's weights are grid-independent (last pooling = (H/4, W/4), then 1x1 convs),
    # so e.g. a 16x16 policy runs on `large` (32x32). Off: a grid mismatch is an error
    grid_transfer: bool = False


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


@dataclass
class EvalConfig:
    """Greedy evaluation on fresh jobs: validation jobs decide, test jobs report.

    Job streams (``sdqn_torchrl/streams.py``): the validation jobs (``jobs`` of them, base seed
    ``validation_seed``) are the periodic evaluation of ``eval.csv`` every ``every_frames``
    frames and every decision taken on job metrics (keep-best ``policy_best.pt``, stopping
    behaviour cloning); the test jobs (``test_jobs``, base seed ``test_seed``) are used only for
    reported numbers (``sdqn-eval``, the pipeline's evaluate stage). ``seed`` is the removed
    single seed of both: setting it fails with a message naming the two keys.
    """

    every_frames: int = 20_000
    jobs: int = 5  # validation jobs (parallel warehouses)
    test_jobs: int = 10  # test jobs of the reported numbers
    # A job stops at whichever cap comes first: max_steps env steps, or max_agent_actions
    # actions summed over the AGVs that have a task (the paper's action length; its unfinished
    # 8-AGV run stops at ~18,000 of them, whatever the fleet size). null: no agent-action cap.
    max_steps: int = 8_000
    max_agent_actions: int | None = 18_000
    validation_seed: int = 12_345
    test_seed: int = 54_321
    seed: int | None = None  # removed (selected and reported on the same jobs): an error if set
    safety_filter: bool = False
    # what replaces a colliding move: "stay" (the paper), "best_safe" (best safe action) or
    # "pibt" (the CS-PIBT shield: PIBT with the network's action values as preferences)
    safety_fallback: str = "stay"
    # sdqn-eval: with a list, every policy is evaluated behind each of these shields ("stay",
    # "best_safe", "pibt" = with pibt_age_fallback, "pibt:K" / "pibt:none" = that K) into
    # shields.json / shields.md, with the override rate per busy agent-step
    shields: list[str] = field(default_factory=list)
    # with safety_fallback=pibt: an agent this many steps past its last goal uses PIBT's
    # distance order and top priority (null: off)
    pibt_age_fallback: int | None = None
    output_suffix: str = ""  # sdqn-eval writes evaluation<suffix>.json / shields<suffix>.json, .md


@dataclass
class LoggerConfig:
    """TorchRL logger: ``csv`` (default), ``tensorboard``, ``wandb`` or ``none``."""

    backend: str = "csv"
    project: str = "sdqn-torchrl"
    log_every_frames: int = 2_000


@dataclass
class CollectorConfig:
    """Where training frames are collected (``training/collectors.py``; ``conf/collector/``).

    ``name``: ``single`` (torchrl ``Collector`` in the learner's process), ``multi_sync`` /
    ``multi_async`` (``MultiSyncCollector`` / ``MultiAsyncCollector``: ``num_workers`` worker
    processes, each with its own ``env.num_envs`` warehouses) or ``distributed``
    (``DistributedCollector``: ``num_workers`` nodes over torch.distributed, ``backend``,
    ``launcher`` ``mp`` (local processes) | ``submitit`` (SLURM, executor parameters in
    ``slurm``) | ``submitit_delayed``, rank 0 listening on ``tcp_port``; ``sync``: each batch
    stacks ``frames_per_batch / num_workers`` frames of every node (default; ``false``:
    first-come-first-served batches, where torchrl 0.15 always serves the lowest ready rank
    first, so a learner slower than one node's collection keeps taking that node's batches).
    ``push_every``: send the policy's weights to the workers after every this many batches
    (default 1: after every update round; ``k > 1`` saves learner CPU at the price of workers
    acting with weights up to ``k`` rounds old, see ``collectors.push_every``).
    """

    name: str = "single"
    num_workers: int = 1
    backend: str = "gloo"
    launcher: str = "mp"
    tcp_port: int = 10_003
    sync: bool = True
    slurm: dict[str, Any] = field(default_factory=dict)
    push_every: int = 1


@dataclass
class CollectConfig:
    """Trajectory dataset of the trained policy (the SNN stage's states)."""

    num_states: int = 60_000
    seed: int = 777  # base seed of the "collect" job stream (sdqn_torchrl/streams.py)
    epsilon: float = 0.05
    # the held-out split is by episode (whole trajectories on one side), drawn at collection
    # time with split_seed and recorded in dataset.json; later stages refuse another fraction/seed
    heldout_fraction: float = 0.2
    split_seed: int = 0
    dedup: bool = False  # drop held-out states that also occur in the training split
    # collect behind the evaluation shield (eval.safety_fallback): a fleet policy visits the
    # states of its deployment instead of early-job jams
    shield: bool = False


@dataclass
class DistillConfig:
    """Hard-label distillation into a bias-free student (the paper's Fig. 3)."""

    enabled: bool = True
    epochs: int = 8
    lr: float = 3e-4
    batch_size: int = 256
    init_from: str = "teacher"  # "student": continue from the run's student.pt
    lr_schedule: str = "constant"  # "cosine": decay lr to 0 over the epochs
    # forward passes of the distillation epochs: fp32, bf16 autocast, or auto (bf16 where the
    # hardware has it, see training/precision.py); keep-best and conversion stay fp32
    precision: str = "fp32"
    # SNN-aware fine-tuning after distillation (training/spiking_finetune.py): epochs of
    # cross-entropy through the converted SNN (cfg.convert's T, k, spike mode); 0 = the paper's
    # recipe (distil, then convert). distill.epochs=0 with init_from=student runs this stage alone.
    snn_epochs: int = 0
    snn_lr: float = 1e-4
    snn_batch_size: int = 128
    # states of the SNN-aware fine-tuning: a random subset (seed) of the training split, which
    # costs T forward passes per state; 0 = all of it
    snn_states: int = 0
    # the internal held-out 10% of the training split (keep-best of both stages): "state"
    # (single states, near-copies of training states) or "episode" (whole training episodes:
    # an estimate of the agreement on unseen episodes; the run's held-out split stays untouched)
    holdout_by: str = "state"
    # more training states: trajectory datasets of the same teacher on other job streams
    # (run directories or trajectories/ folders collected with another collect.seed); all their
    # states join the training side, the run's own held-out episodes stay the only measured ones
    extra_trajectories: list[str] = field(default_factory=list)


@dataclass
class ConvertConfig:
    """ANN-to-SNN conversion (sinabs IF neurons) and its conversion-rate sweeps."""

    timesteps: int = 4
    first_layer_scale: float = 7.0
    spike_mode: str = "multi"  # "single": at most one spike per neuron and step (chip-like)
    readout: str = "spikes"
    sweep_scales: list[float] = field(default_factory=lambda: [1.0, 3.0, 5.0, 7.0])
    sweep_timesteps: list[int] = field(default_factory=lambda: [1, 2, 4, 8, 16, 32, 64, 128])
    sweep_spike_modes: list[str] = field(default_factory=lambda: ["multi", "single"])
    sweep_states: int = 4_000  # held-out states of the k / spike-mode sweeps and snn.json (0: all)
    sweep_timesteps_states: int = 1_000  # held-out states of the (costly) T sweep
    # files conversion<suffix>.md/.csv, snn<suffix>.json, cr_vs_timesteps<suffix>.png
    output_suffix: str = ""


@dataclass
class ExportConfig:
    """Neuromorphic export: Speck check, 8-bit discretisation, NIR, energy estimates."""

    enabled: bool = True
    nir: bool = True
    speck_device: str = "speck2fmodule"
    deploy: bool = False  # needs SynSense's samna SDK and a device
    energy_states: int = 512


@dataclass
class RolloutConfig:
    """``sdqn-rollout``: an animation of one job driven by a policy (``policy``, ``planner``)."""

    steps: int = 300  # env steps animated (0: until the job ends, at most eval.max_steps)
    every: int = 1  # draw every n-th step
    job_seed: int | None = None  # the job (env seed); default: the test stream's seed
    safety_filter: bool | None = (
        None  # None: as sdqn-eval (ann/planner: eval.safety_filter; student/snn: on)
    )
    out: str | None = (
        None  # path stem of .gif/.mp4/.png; default: <source or Hydra dir>/rollout_<policy>
    )
    fps: int = 10
    cell_pixels: int = 0  # 0: the smallest cell size giving a grid of at least 512 px
    mp4: bool = True  # also an MP4 when imageio's ffmpeg plugin (imageio-ffmpeg) is installed
    png_step: int = -1  # index of the drawn frame also saved as PNG (-1: the last one)


@dataclass
class TrainConfig:
    """A whole training run (``sdqn-train``)."""

    env: EnvConfig = field(default_factory=EnvConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    stall: StallConfig = field(default_factory=StallConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    collect: CollectConfig = field(default_factory=CollectConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    convert: ConvertConfig = field(default_factory=ConvertConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    source: str | None = None  # run directory holding an earlier stage's artefacts
    # which trained ANN of source= every stage reads (collect, distill, convert, sdqn-eval,
    # export, sdqn-rollout): "best" = policy_best.pt (selected on the validation jobs), "last" =
    # policy.pt (the weights at the end of training), "auto" = policy_best.pt when the run has
    # it, else policy.pt (archived results folders hold only a policy.pt: the selected weights)
    source_checkpoint: str = "auto"
    policy: str = "ann"  # sdqn-eval: "ann", "student" or "snn"; sdqn-rollout also "planner"
    planner: str = "shortest_path"  # sdqn-rollout policy=planner: shortest_path|pibt|token_passing
    experiment: str = "custom"
    seed: int = 0
    device: str = "cpu"
    # compute dtype of the ANN's forward passes in training (collection, updates, evaluation):
    # "auto" (bf16 on CUDA or a CPU with AMX / AVX-512-BF16, else fp32), "fp32" or "bf16"
    # (training/precision.py). Weights, optimizer state, targets and losses stay fp32.
    precision: str = "auto"
    threads: int = 0  # torch threads (0: leave torch's default)
    # "auto": glibc keeps freed tensor memory in the process instead of faulting it in again
    # every update (training/allocator.py); "system": malloc's defaults
    allocator: str = "auto"
    checkpoint_every_frames: int = 50_000
    save_buffer: bool = False
    resume: str | None = None  # a run directory or a checkpoint path
    # keys a resume may change although they define what the run learns (e.g. [algo.lr]);
    # algo.total_frames and eval.every_frames may always change (checkpointing.RESUME_FREE)
    resume_allow: list[str] = field(default_factory=list)
    progress: bool = True
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept with the run


@dataclass
class ReportConfig:
    """``sdqn-report``: which run directories feed the paper's tables (``conf/report/*.yaml``).

    ``fleet_runs``: fleet size -> run directory (``conversion*.csv``, ``shields.json`` /
    ``evaluation.json``, ``snn.json``, ``export/``), or a list of them, newest first (each file
    from the first directory that has it; job rows merged by policy and shield), ``null`` = not
    run. ``cl_runs``: entries
    ``{agvs, cl, eval_csv}`` (``eval_csv`` may be a list, the first existing file is read). ``algorithm_runs``: name -> ``{cl, eval_csv}``. ``paper``: the
    paper's own numbers (``table1``, ``table2``, ``table3``), transcribed as data.
    """

    out_dir: str = "results/paper"
    timesteps: int = 4
    scales: list[float] = field(default_factory=lambda: [1.0, 3.0, 5.0, 7.0])
    fleet_runs: dict[str, Any] = field(default_factory=dict)
    cl_runs: list[Any] = field(default_factory=list)
    algorithm_runs: dict[str, Any] = field(default_factory=dict)
    latency: str | None = None
    planners: list[str] = field(default_factory=list)
    paper: dict[str, Any] = field(default_factory=dict)


@dataclass
class ArchiveConfig:
    """``sdqn-archive``: copy named artefacts of a run into a results folder (``conf/archive.yaml``).

    ``source``: the run directory; ``out``: the results folder; ``files``: paths relative to
    ``source``, archived under the same relative path with SHA-256 and provenance in
    ``out/ARCHIVE.json`` (:func:`sdqn_torchrl.provenance.archive_files`). ``overwrite``: replace
    a file of ``out`` whose bytes differ. ``forget``: names whose records to drop from
    ``out/ARCHIVE.json`` (the files stay), once a command rewrites them in place.
    """

    source: str | None = None
    out: str | None = None
    files: list[str] = field(default_factory=list)
    overwrite: bool = False
    forget: list[str] = field(default_factory=list)


def register_configs() -> None:
    """Register the schemas in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=TrainConfig)
    cs.store(name="base_report", node=ReportConfig)
    cs.store(name="base_archive", node=ArchiveConfig)
