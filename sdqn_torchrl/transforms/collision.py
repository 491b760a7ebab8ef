"""Collision-allowing exploration (the paper's Algorithm 1) as a TorchRL transform."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key

from sdqn_torchrl.transforms._counter import EpisodeCounter

__all__ = ["CollisionAllowance"]


class CollisionAllowance(EpisodeCounter):
    """Lets an episode survive up to ``limit`` collisions, then truncates it (paper, Algorithm 1).

    The wrapped env reports, per step and per agent, whether the attempted move was blocked
    (``collision_key``, bool, for example ``("agents", "collision")`` of shape ``[*B, A, 1]``). The
    transform keeps a per-environment counter ``count_key`` (int64 ``[*B, 1]``) of collisions since
    the environment's last reset. A step in which ``k`` agents collide adds ``k``: the count is the
    number of colliding agent-steps summed over agents, so with one agent it is exactly the paper's
    ``c_count``. While ``count <= limit`` the episode goes on (the env has already left the
    colliding AGVs on their previous cell, which is the paper's "revert to the previous
    position"); on the step where ``count > limit`` the episode is **truncated**: every key of
    ``done_keys`` is set to ``True``, by default all ``"done"`` and ``"truncated"`` leaves of the
    parent's done spec (the root ones and the per-agent ``("agents", "done")``), so collectors
    reset the environment. ``"terminated"`` is left alone: the limit is a rule of the exploration
    scheme, not a terminal state of the warehouse, so every AGV's Q-target still bootstraps
    through that step (a colliding AGV's penalty is in its reward). Real terminals (leg ends,
    the env's own ``("agents", "terminated")``) stay as the env wrote them. Pass
    ``done_keys=[...]`` with the ``"terminated"`` leaves to get the old "terminate everyone"
    behaviour.

    ``limit=0`` is the strict baseline: the first collision ends the episode.

    The counter lives in the tensordict (observation and state spec, like
    :class:`~torchrl.envs.StepCounter`), so it travels with the data, is visible in rollouts
    (``("next", count_key)``) and is reset per environment on partial resets (``"_reset"``).

    Args:
        limit: collisions allowed per episode (the paper's ``CL``); the episode ends on the
            ``limit + 1``-th colliding agent-step. Must be ``>= 0``.
        collision_key: bool entry written by the env at every step (``[*B, ...]``; all non-batch
            entries are summed).
        count_key: where the per-environment count is written (``[*B, 1]`` int64).
        reward_key: reward entry, only used when ``penalty`` is given.
        penalty: if not ``None``, the reward of every colliding agent is *replaced* by this value
            (the paper's ``R_fail``); by default the env's own collision reward is kept. The reward
            entry must have the collision entry's shape.
        done_keys: the done-like entries set to ``True`` when the limit is exceeded. Defaults to
            every leaf called ``"done"`` or ``"truncated"`` in the parent's done spec.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(
        ...     RMFSEnv(layout="paper", num_agvs=2, batch_size=[4], seed=0),
        ...     CollisionAllowance(limit=3),
        ... )
        >>> td = env.rollout(100)  # random actions; stops when the first episode ends
        >>> td["next", "collision_count"].shape[-1]
        1
        >>> ended = td["next", "truncated"][:, -1].squeeze(-1)
        >>> bool((td["next", "collision_count"][:, -1].squeeze(-1)[ended] > 3).all())
        True
    """

    done_leaves = ("done", "truncated")
    required_leaf = "truncated"
    input_arg, input_what = "collision_key", "boolean per-step collision"

    def __init__(
        self,
        limit: int,
        collision_key: NestedKey = ("agents", "collision"),
        count_key: NestedKey = "collision_count",
        reward_key: NestedKey = ("agents", "reward"),
        penalty: float | None = None,
        done_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        if int(limit) != limit or limit < 0:
            raise ValueError(
                f"CollisionAllowance: limit must be a non-negative integer, got {limit!r}. "
                "Use limit=0 for 'the first collision ends the episode'."
            )
        super().__init__(collision_key, count_key, done_keys)
        self.limit = int(limit)
        self.collision_key = unravel_key(collision_key)
        self.reward_key = unravel_key(reward_key)
        self.penalty = None if penalty is None else float(penalty)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        collision = self.step_input(next_tensordict)
        batch_size = next_tensordict.batch_size
        count = self.previous_count(tensordict)
        collided_steps = collision.reshape(*batch_size, -1).sum(-1, keepdim=True)
        count = count + collided_steps
        next_tensordict.set(self.count_key, count)

        if self.penalty is not None:
            reward = next_tensordict.get(self.reward_key)
            if reward.shape != collision.shape:
                raise ValueError(
                    f"CollisionAllowance: penalty needs {self.reward_key!r} (shape "
                    f"{tuple(reward.shape)}) and {self.collision_key!r} (shape "
                    f"{tuple(collision.shape)}) to have the same shape."
                )
            next_tensordict.set(
                self.reward_key,
                torch.where(collision.bool(), torch.full_like(reward, self.penalty), reward),
            )
        self.end_episodes(next_tensordict, count > self.limit)
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(limit={self.limit}, collision_key={self.collision_key}, "
            f"count_key={self.count_key}, penalty={self.penalty})"
        )
