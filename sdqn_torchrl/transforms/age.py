"""Per-agent steps since the last goal: the priority of PIBT-style fleet planners, as a state entry."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from sdqn_torchrl.transforms._utils import reset_mask

__all__ = ["StepsSinceGoal"]


class StepsSinceGoal(Transform):
    """Counts, per agent, the env steps since it last reached a target (or since the reset).

    PIBT (Okumura et al. 2019) gives priority to the agent that has waited longest for its goal;
    a network imitating it needs that order in its observation
    (:class:`~sdqn_torchrl.transforms.BinaryMapEncoder`'s ``higher_priority`` plane). The count
    is an observation and a state entry (int64 ``[*B, A, 1]``): it is handed back to ``_step``
    with the action, set to 0 on the step an agent's ``goal_key`` is set and on (partial) resets.

    Args:
        goal_key: bool ``[*B, A, 1]`` "target reached this step" entry of the env.
        age_key: where the count is written.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0), StepsSinceGoal())
        >>> td = env.rollout(5, break_when_any_done=False)
        >>> td["next", "agents", "goal_age"][:, -1].squeeze(-1)  # random actions: no goal yet
        tensor([[5, 5],
                [5, 5],
                [5, 5]])
    """

    invertible = False

    def __init__(
        self,
        goal_key: NestedKey = ("agents", "goal_reached"),
        age_key: NestedKey = ("agents", "goal_age"),
    ) -> None:
        self.goal_key = unravel_key(goal_key)
        self.age_key = unravel_key(age_key)
        super().__init__(in_keys=[self.goal_key], out_keys=[self.age_key])

    def _spec(self, goal_spec, device) -> Bounded:
        return Bounded(
            low=0,
            high=torch.iinfo(torch.int64).max,
            shape=goal_spec.shape,
            dtype=torch.int64,
            device=device,
        )

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        goal = next_tensordict.get(self.goal_key, None)
        if goal is None:
            raise KeyError(
                f"StepsSinceGoal: the env step did not write {self.goal_key!r}; set goal_key= to "
                "the env's per-agent 'target reached' entry."
            )
        age = tensordict.get(self.age_key, None)
        if age is None:
            raise KeyError(
                f"StepsSinceGoal: {self.age_key!r} is missing from the input tensordict. Step from "
                "the output of env.reset() (or a step_mdp of the previous step)."
            )
        next_tensordict.set(self.age_key, torch.where(goal.reshape(age.shape), 0, age + 1))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        goal = tensordict_reset.get(self.goal_key)
        batch_size = tensordict_reset.batch_size
        reset = reset_mask(tensordict, batch_size, goal.device)
        age = None if tensordict is None else tensordict.get(self.age_key, None)
        zeros = torch.zeros(goal.shape, dtype=torch.int64, device=goal.device)
        if age is None:
            age = zeros
        reset = reset.reshape(*batch_size, *([1] * (goal.dim() - len(batch_size))))
        tensordict_reset.set(self.age_key, torch.where(reset, zeros, age))
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        try:
            goal_spec = observation_spec[self.goal_key]
        except KeyError as err:
            raise KeyError(
                f"StepsSinceGoal: the env has no {self.goal_key!r} observation; set goal_key=."
            ) from err
        observation_spec[self.age_key] = self._spec(goal_spec, observation_spec.device)
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        goal_spec = self.parent.full_observation_spec[self.goal_key]
        input_spec = input_spec.clone()
        if input_spec.get("full_state_spec", None) is None:
            input_spec["full_state_spec"] = Composite(
                shape=input_spec.shape, device=input_spec.device
            )
        state = input_spec["full_state_spec"]
        # the group sub-Composite must carry the agent dim ([*B, A], not [*B])
        group = self.age_key[:-1]
        if group and group not in state.keys(True):
            state[group] = Composite(shape=goal_spec.shape[:-1], device=input_spec.device)
        state[self.age_key] = self._spec(goal_spec, input_spec.device)
        return input_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "StepsSinceGoal counts along an env's trajectory: it only works inside a "
            "TransformedEnv (step/reset), not on stored batches."
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(goal_key={self.goal_key}, age_key={self.age_key})"
