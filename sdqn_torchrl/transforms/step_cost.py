"""Reward terms of shielded training: a cost per busy-AGV action, a penalty per shield override."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs.transforms import Transform

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["BusyStepCost", "OverridePenalty"]


class _AgentRewardCharge(Transform):
    """Subtracts ``weight`` from the reward of every agent that :meth:`_charged` flags."""

    def __init__(self, weight: float, name: str, reward_key: NestedKey) -> None:
        if not weight >= 0:
            raise ValueError(f"{type(self).__name__}: {name} must be >= 0, got {weight}.")
        super().__init__(in_keys=[], out_keys=[])
        self.weight = float(weight)
        self.reward_key = unravel_key(reward_key)

    def _charged(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        raise NotImplementedError

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.reward_key)
        flags = self._charged(tensordict, next_tensordict).reshape(reward.shape)
        next_tensordict.set(self.reward_key, reward - flags.to(reward.dtype) * self.weight)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # the term acts on the step's reward only
        return tensordict


class BusyStepCost(_AgentRewardCharge):
    """Subtracts ``cost`` from the reward of every agent that has a task during the step.

    The paper's "action length" is the number of actions summed over the AGVs that have a task
    (idle AGVs do not count). Charging each such action ``cost`` while a finished leg pays the
    env's goal reward makes the return of a leg ``goal_reward - cost * (its length)``: an agent
    maximises it by finishing its legs in fewer actions, waits included, which is the metric.
    Busy means ``phase != idle`` at time ``t`` (read from the step's input, before the step).

    Args:
        cost: the charge per busy-agent step (>= 0).
        reward_key: per-agent reward in ``"next"`` (``[*B, A, 1]``).
        phase_key: per-agent task phase at time ``t`` (``[*B, A]``).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(RMFSEnv(num_agvs=2, batch_size=[3], seed=0), BusyStepCost(0.01))
        >>> td = env.rollout(5)
        >>> bool((td["next", "agents", "reward"] <= 1.0 - 0.01 + 1e-6).all())
        True
    """

    def __init__(
        self,
        cost: float,
        reward_key: NestedKey = ("agents", "reward"),
        phase_key: NestedKey = ("agents", "phase"),
    ) -> None:
        super().__init__(cost, "cost", reward_key)
        self.phase_key = unravel_key(phase_key)

    @property
    def cost(self) -> float:
        return self.weight

    def _charged(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        return tensordict.get(self.phase_key) != PHASE_IDLE

    def __repr__(self) -> str:
        return f"{type(self).__name__}(cost={self.cost})"


class OverridePenalty(_AgentRewardCharge):
    """Subtracts ``penalty`` from the reward of every agent whose move a shield changed.

    Goes after a :class:`~sdqn_torchrl.transforms.SafetyFilter` in the same ``Compose``: it reads
    the filter's per-agent override flag of the step (``override_key`` in ``"next"``). With a
    replay that stores the network's *proposal*, the penalty teaches the network to propose
    moves the shield accepts (Alshiekh et al., "Safe Reinforcement Learning via Shielding",
    AAAI 2018).

    Args:
        penalty: the charge per overridden agent-step (>= 0).
        reward_key: per-agent reward in ``"next"`` (``[*B, A, 1]``).
        override_key: the shield's per-agent flags in ``"next"`` (bool ``[*B, A, 1]``).

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> from sdqn_torchrl.transforms import SafetyFilter
        >>> env = TransformedEnv(
        ...     RMFSEnv(num_agvs=8, batch_size=[4], seed=0),
        ...     Compose(SafetyFilter(), OverridePenalty(0.5)),
        ... )
        >>> td = env.rollout(20)
        >>> overridden = td["next", "agents", "safety_override"]
        >>> bool((td["next", "agents", "reward"][overridden] <= 0.5).all())
        True
    """

    def __init__(
        self,
        penalty: float,
        reward_key: NestedKey = ("agents", "reward"),
        override_key: NestedKey = ("agents", "safety_override"),
    ) -> None:
        super().__init__(penalty, "penalty", reward_key)
        self.override_key = unravel_key(override_key)

    @property
    def penalty(self) -> float:
        return self.weight

    def _charged(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        override = next_tensordict.get(self.override_key, None)
        if override is None:
            raise KeyError(
                f"OverridePenalty: no {self.override_key!r} in the step's output; put a "
                "SafetyFilter before it in the same Compose (or set override_key=)."
            )
        return override

    def __repr__(self) -> str:
        return f"{type(self).__name__}(penalty={self.penalty})"
