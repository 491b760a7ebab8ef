"""Truncate episodes that stop making progress (no agent reaches a target for too long)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from sdqn_torchrl.transforms._utils import batch_view, reset_mask

__all__ = ["StallLimit"]


class StallLimit(Transform):
    """Truncates an episode after ``max_steps`` consecutive steps without any leg target reached.

    Collision-allowing exploration (:class:`CollisionAllowance`) ends episodes that collide too
    often, but not the other way a young epsilon-greedy Q-network fails: circling between free
    cells, which costs no collision. With the paper's whole-job episodes (up to 18,000 steps) one
    such loop fills the replay buffer with near-identical transitions until the time limit. This
    transform counts, per environment, the steps since the last goal event of any agent (or
    since the reset) in ``count_key`` and, when the count exceeds ``max_steps``, sets every
    ``"done"`` and ``"truncated"`` leaf: the collector resets that warehouse, and the Q-target
    still bootstraps through the step (``"terminated"`` is untouched: running out of time is not
    a failure state of the MDP). It is the training-time twin of the evaluation's stall limit.

    ``max_steps`` should exceed the longest shortest leg (on the paper layout about 30 steps),
    so that a policy that makes progress is never cut.

    Args:
        max_steps: steps allowed without a goal event; must be ``>= 1``.
        goal_key: bool entry written by the env at every step (``[*B, ...]``; any non-batch entry
            set counts as progress).
        count_key: where the per-environment count is written (``[*B, 1]`` int64).
        done_keys: the entries set to ``True`` on truncation. Defaults to every leaf called
            ``"done"`` or ``"truncated"`` in the parent's done spec.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(
        ...     RMFSEnv(layout="paper", num_agvs=1, batch_size=[2], seed=0), StallLimit(max_steps=5)
        ... )
        >>> td = env.rollout(100, break_when_any_done=False)  # random actions
        >>> bool((td["next", "stall_steps"] <= 6).all())
        True
    """

    invertible = False

    def __init__(
        self,
        max_steps: int,
        goal_key: NestedKey = ("agents", "goal_reached"),
        count_key: NestedKey = "stall_steps",
        done_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(
                f"StallLimit: max_steps must be an integer >= 1, got {max_steps!r} (leave the "
                "transform out to never truncate)."
            )
        super().__init__(in_keys=[unravel_key(goal_key)], out_keys=[unravel_key(count_key)])
        self.max_steps = int(max_steps)
        self.goal_key = unravel_key(goal_key)
        self.count_key = unravel_key(count_key)
        self._done_keys_arg = None if done_keys is None else [unravel_key(k) for k in done_keys]
        self._done_keys = self._done_keys_arg

    @property
    def done_keys(self) -> list[NestedKey]:
        """The entries the transform sets when the episode is truncated."""
        if self._done_keys is not None:
            return self._done_keys
        if self.parent is None:
            raise RuntimeError(
                "StallLimit: done_keys can only be discovered once the transform is attached to "
                "an env; pass done_keys=[...] to use it stand-alone."
            )
        keys = [
            unravel_key(key)
            for key in self.parent.full_done_spec.keys(True, True)
            if (key if isinstance(key, str) else key[-1]) in ("done", "truncated")
        ]
        if not any((k if isinstance(k, str) else k[-1]) == "truncated" for k in keys):
            raise KeyError(
                "StallLimit: the parent env declares no 'truncated' entry in its done spec; pass "
                "done_keys=[...] explicitly."
            )
        self._done_keys = keys
        return keys

    def set_container(self, container) -> None:
        self._done_keys = self._done_keys_arg  # discovered keys belong to the previous parent
        super().set_container(container)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        batch_size = tensordict_reset.batch_size
        reset = reset_mask(tensordict, batch_size, tensordict_reset.device)
        count = tensordict.get(self.count_key, None)
        if count is None:
            count = torch.zeros((*batch_size, 1), dtype=torch.int64, device=reset.device)
        tensordict_reset.set(self.count_key, torch.where(reset, 0, count))
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        goal = next_tensordict.get(self.goal_key, None)
        if goal is None:
            raise KeyError(
                f"StallLimit: the env step did not write {self.goal_key!r}; set goal_key= to the "
                "env's boolean 'target reached this step' entry."
            )
        count = tensordict.get(self.count_key, None)
        if count is None:
            raise KeyError(
                f"StallLimit: {self.count_key!r} is missing from the input tensordict. Step from "
                "the output of env.reset() (or a step_mdp of the previous step)."
            )
        batch_size = next_tensordict.batch_size
        progress = goal.reshape(*batch_size, -1).any(-1, keepdim=True)
        count = torch.where(progress, 0, count + 1)
        next_tensordict.set(self.count_key, count)
        exceeded = count > self.max_steps
        for key in self.done_keys:
            flag = next_tensordict.get(key)
            next_tensordict.set(key, flag | batch_view(exceeded, flag))
        return next_tensordict

    def _count_spec(self, batch_shape: torch.Size, device) -> Bounded:
        return Bounded(
            low=0,
            high=torch.iinfo(torch.int64).max,
            shape=(*batch_shape, 1),
            dtype=torch.int64,
            device=device,
        )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.count_key] = self._count_spec(
            observation_spec.shape, observation_spec.device
        )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        input_spec = input_spec.clone()
        if input_spec.get("full_state_spec", None) is None:
            input_spec["full_state_spec"] = Composite(
                shape=input_spec.shape, device=input_spec.device
            )
        input_spec["full_state_spec"][self.count_key] = self._count_spec(
            input_spec.shape, input_spec.device
        )
        return input_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "StallLimit counts steps along an env's trajectory: it only works inside a "
            "TransformedEnv (step/reset), not on stored batches."
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(max_steps={self.max_steps}, goal_key={self.goal_key})"
