"""Reusable TensorDict transforms of the SDQN-RMFS method.

* :class:`CollisionAllowance`: collision-allowing exploration (Algorithm 1).
* :class:`BinaryMapEncoder`: the SNN-friendly binary state planes.
* :class:`DistanceShaping`: the distance-based shaped reward (eq. 2).
* :class:`StallLimit`: truncates training episodes that stop reaching targets.
* :class:`SafetyFilter`: the deployment action detection (colliding moves become "stay").
* :class:`StepsSinceGoal`: per-agent steps since the last goal (a fleet planner's priority).
* :class:`BusyStepCost`, :class:`OverridePenalty`: reward terms of shielded training (a cost per
  busy-AGV action, a penalty per shield override).

Each one is a :class:`torchrl.envs.Transform` whose keys are constructor arguments (defaults: the
keys of :class:`sdqn_torchrl.envs.RMFSEnv`), so it can wrap any TorchRL grid env.
"""

from __future__ import annotations

from sdqn_torchrl.transforms.age import StepsSinceGoal
from sdqn_torchrl.transforms.collision import CollisionAllowance
from sdqn_torchrl.transforms.encoding import BinaryMapEncoder
from sdqn_torchrl.transforms.safety import SafetyFilter
from sdqn_torchrl.transforms.shaping import DistanceShaping
from sdqn_torchrl.transforms.stall import StallLimit
from sdqn_torchrl.transforms.step_cost import BusyStepCost, OverridePenalty

__all__ = [
    "BinaryMapEncoder",
    "BusyStepCost",
    "CollisionAllowance",
    "DistanceShaping",
    "OverridePenalty",
    "SafetyFilter",
    "StallLimit",
    "StepsSinceGoal",
]
