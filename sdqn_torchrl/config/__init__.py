"""Dataclass schemas of the Hydra configuration, mirrored 1:1 by the YAML groups in ``conf/``
(``sdqn_torchrl/conf`` in the package; the repository's top-level ``conf/`` links to it).

Registered in Hydra's ``ConfigStore`` as ``base_config`` (the schema ``conf/config.yaml`` starts
from) and ``schema/algo/<option>`` (one per ``conf/algo/*.yaml``, :mod:`sdqn_torchrl.config.algo`),
so a wrong key, a key of another algorithm or a wrong type fails with Hydra's message before
anything runs. The
library functions take these dataclasses (or any object with the same attributes), so they can
be called without Hydra. :func:`compose_run_config` (:mod:`sdqn_torchrl.config.run_config`) makes
a run directory's recorded ``config.json`` the base of every stage that reads the run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sdqn_torchrl.config.algo import (
    ALGO_SCHEMAS,
    A2CConfig,
    AlgoConfig,
    DDQNConfig,
    DuelingDQNConfig,
    GuidedDDQNConfig,
    IPPOConfig,
    MAPPOConfig,
    PolicyGradientConfig,
    PPOConfig,
    QMIXConfig,
    VDNConfig,
    check_algo,
)
from sdqn_torchrl.config.env import (
    CollisionConfig,
    EncoderConfig,
    EnvConfig,
    ModelConfig,
    ShapingConfig,
    StallConfig,
)
from sdqn_torchrl.config.run_config import (
    INVOCATION_KEYS,
    NETWORK_KEYS,
    RUN_CONFIG_FILE,
    RUN_KEYS,
    RUN_SECTIONS,
    command_line_keys,
    compose_run_config,
    read_run_config,
)
from sdqn_torchrl.config.stages import (
    CollectConfig,
    ConvertConfig,
    DistillConfig,
    ExportConfig,
    RolloutConfig,
)
from sdqn_torchrl.config.training import CollectorConfig, EvalConfig, LoggerConfig

__all__ = [
    "EnvConfig",
    "CollisionConfig",
    "StallConfig",
    "ShapingConfig",
    "EncoderConfig",
    "ModelConfig",
    "AlgoConfig",
    "ALGO_SCHEMAS",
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
    "check_algo",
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
    "RUN_CONFIG_FILE",
    "RUN_SECTIONS",
    "RUN_KEYS",
    "NETWORK_KEYS",
    "INVOCATION_KEYS",
    "read_run_config",
    "command_line_keys",
    "compose_run_config",
]


@dataclass
class TrainConfig:
    """A whole training run (``sdqn-train``)."""

    env: EnvConfig = field(default_factory=EnvConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    stall: StallConfig = field(default_factory=StallConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    algo: AlgoConfig = field(default_factory=DDQNConfig)  # one schema per conf/algo/*.yaml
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
    # algo.total_frames and eval.every_frames may always change (training/resume.py RESUME_FREE)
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
    ``{agvs, cl, eval_csv}`` (``eval_csv`` may be a list, the first existing file is read). ``algorithm_runs``: name -> ``{cl, eval_csv}``. ``decisions``: the JSON of ``benchmarks/learned_vs_planners.py`` (latency per decision with the
    shield). ``paper``: the
    paper's own numbers (``table1``, ``table2``, ``table3``), transcribed as data.
    """

    out_dir: str = "results/paper"
    timesteps: int = 4
    scales: list[float] = field(default_factory=lambda: [1.0, 3.0, 5.0, 7.0])
    fleet_runs: dict[str, Any] = field(default_factory=dict)
    cl_runs: list[Any] = field(default_factory=list)
    algorithm_runs: dict[str, Any] = field(default_factory=dict)
    latency: str | None = None
    decisions: str | None = None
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
    # algo starts as the common base, so each conf/algo/*.yaml can bring its own schema (a
    # subclass: merged in place of the base, then only its keys are accepted)
    cs.store(name="base_config", node=TrainConfig(algo=AlgoConfig()))
    for option, schema in ALGO_SCHEMAS.items():
        cs.store(group="schema/algo", name=option, node=schema)
    cs.store(name="base_report", node=ReportConfig)
    cs.store(name="base_archive", node=ArchiveConfig)
