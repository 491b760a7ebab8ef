"""Schemas of the stages after training: collect, distill, convert, export, rollout."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["CollectConfig", "DistillConfig", "ConvertConfig", "ExportConfig", "RolloutConfig"]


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
    # quantisation-aware distillation: the training forward passes quantise activations like the
    # converted SNN (cfg.convert's T, k, spike mode; training/distill.py spike_count_logits) and
    # keep-best reads the SNN's agreement; fp32 only
    quantized: bool = False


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
