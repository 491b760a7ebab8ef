"""Truncate episodes that stop making progress (no agent reaches a target for too long)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

from sdqn_torchrl.transforms._counter import EpisodeCounter

__all__ = ["StallLimit"]


class StallLimit(EpisodeCounter):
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

    done_leaves = ("done", "truncated")
    required_leaf = "truncated"
    input_arg, input_what = "goal_key", "boolean 'target reached this step'"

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
        super().__init__(goal_key, count_key, done_keys)
        self.max_steps = int(max_steps)
        self.goal_key = unravel_key(goal_key)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        goal = self.step_input(next_tensordict)
        count = self.previous_count(tensordict)
        progress = goal.reshape(*next_tensordict.batch_size, -1).any(-1, keepdim=True)
        count = torch.where(progress, 0, count + 1)
        next_tensordict.set(self.count_key, count)
        self.end_episodes(next_tensordict, count > self.max_steps)
        return next_tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(max_steps={self.max_steps}, goal_key={self.goal_key})"
