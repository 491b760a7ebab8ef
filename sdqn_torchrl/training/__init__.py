"""Training stages as library functions (testable without Hydra)."""

from __future__ import annotations

from sdqn_torchrl.training.allocator import ALLOCATORS, configure_allocator
from sdqn_torchrl.training.checkpointing import CheckpointMismatchError, resolve_resume
from sdqn_torchrl.training.collectors import COLLECTORS, make_collector, push_weights
from sdqn_torchrl.training.distill import bias_free_copy, distill
from sdqn_torchrl.training.dqn import build_qnet, make_qvalue_actor, train_dqn
from sdqn_torchrl.training.env_factory import make_env, observation_channels
from sdqn_torchrl.training.guided import ExpertLabeller, agents_to_samples
from sdqn_torchrl.training.imitation import behaviour_cloning_step, margin_loss
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.policy_files import load_policy_weights, load_qnet, trained_policy_file
from sdqn_torchrl.training.policy_gradient import train_policy_gradient
from sdqn_torchrl.training.precision import check_precision_config, resolve_precision
from sdqn_torchrl.training.resume import check_architecture

__all__ = [
    "ALLOCATORS",
    "COLLECTORS",
    "CheckpointMismatchError",
    "ExpertLabeller",
    "InferencePolicy",
    "agents_to_samples",
    "behaviour_cloning_step",
    "bias_free_copy",
    "build_qnet",
    "check_architecture",
    "configure_allocator",
    "distill",
    "load_policy_weights",
    "load_qnet",
    "make_collector",
    "make_env",
    "make_qvalue_actor",
    "margin_loss",
    "observation_channels",
    "push_weights",
    "check_precision_config",
    "resolve_precision",
    "resolve_resume",
    "train_dqn",
    "train_policy_gradient",
    "trained_policy_file",
]
