"""The per-environment counter behind CollisionAllowance and StallLimit (private)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from sdqn_torchrl.transforms._utils import batch_view, reset_mask

__all__ = ["EpisodeCounter", "count_spec", "reset_count", "with_state_entry"]


def count_spec(batch_shape: torch.Size, device) -> Bounded:
    """Spec of a non-negative int64 ``[*B, 1]`` counter."""
    return Bounded(
        low=0,
        high=torch.iinfo(torch.int64).max,
        shape=(*batch_shape, 1),
        dtype=torch.int64,
        device=device,
    )


def with_state_entry(input_spec: Composite, key: NestedKey, spec) -> Composite:
    """``input_spec`` with ``key`` added to its state spec (as ``StepCounter`` does), so the value
    of step t is handed back to ``_step`` and ``_reset`` together with the action."""
    input_spec = input_spec.clone()
    if input_spec.get("full_state_spec", None) is None:
        input_spec["full_state_spec"] = Composite(shape=input_spec.shape, device=input_spec.device)
    input_spec["full_state_spec"][key] = spec
    return input_spec


def reset_count(
    tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase, count_key: NestedKey
) -> None:
    """Write ``count_key`` into ``tensordict_reset``: 0 for the environments being reset, the
    running count (``tensordict``'s) for the others (partial resets)."""
    batch_size = tensordict_reset.batch_size
    reset = reset_mask(tensordict, batch_size, tensordict_reset.device)
    count = None if tensordict is None else tensordict.get(count_key, None)
    if count is None:
        count = torch.zeros((*batch_size, 1), dtype=torch.int64, device=reset.device)
    tensordict_reset.set(count_key, torch.where(reset, 0, count))


class EpisodeCounter(Transform):
    """A per-environment int64 counter ``[*B, 1]`` that ends episodes once it passes a limit.

    Subclasses read ``in_key`` in ``_step``, update the counter and call :meth:`end_episodes`.
    The counter is an observation and a state entry, starts at 0 and is zeroed per environment on
    (partial) resets. ``done_leaves`` names the done-spec leaves set when an episode ends (all of
    them, root and per-group, unless ``done_keys`` is given); ``required_leaf``, if set, must be
    among the discovered ones.
    """

    invertible = False
    done_leaves: tuple[str, ...] = ("done",)
    required_leaf: str | None = None
    #: constructor argument naming ``in_key``, and what the entry is (for error messages)
    input_arg: str = "in_key"
    input_what: str = "per-step"

    def __init__(
        self, in_key: NestedKey, count_key: NestedKey, done_keys: Sequence[NestedKey] | None
    ) -> None:
        super().__init__(in_keys=[unravel_key(in_key)], out_keys=[unravel_key(count_key)])
        self.count_key = unravel_key(count_key)
        self._done_keys_arg = None if done_keys is None else [unravel_key(k) for k in done_keys]
        self._done_keys = self._done_keys_arg

    @property
    def done_keys(self) -> list[NestedKey]:
        """The done-like entries set to ``True`` when an episode ends."""
        if self._done_keys is not None:
            return self._done_keys
        name = type(self).__name__
        if self.parent is None:
            raise RuntimeError(
                f"{name}: done_keys can only be discovered once the transform is attached to an "
                "env; pass done_keys=[...] to use it stand-alone."
            )
        keys = [
            unravel_key(key)
            for key in self.parent.full_done_spec.keys(True, True)
            if (key if isinstance(key, str) else key[-1]) in self.done_leaves
        ]
        leaves = {k if isinstance(k, str) else k[-1] for k in keys}
        required = self.required_leaf
        if not keys or (required is not None and required not in leaves):
            wanted = f"'{required}'" if required else "/".join(f"'{x}'" for x in self.done_leaves)
            raise KeyError(
                f"{name}: the parent env declares no {wanted} entry in its done spec; pass "
                "done_keys=[...] explicitly."
            )
        self._done_keys = keys
        return keys

    def set_container(self, container) -> None:
        self._done_keys = self._done_keys_arg  # discovered keys belong to the previous parent
        super().set_container(container)

    def step_input(self, next_tensordict: TensorDictBase) -> torch.Tensor:
        """The env's per-step entry the counter reads (``in_keys[0]``), with a clear error."""
        value = next_tensordict.get(self.in_keys[0], None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__}: the env step did not write {self.in_keys[0]!r}; set "
                f"{self.input_arg}= to the env's {self.input_what} entry."
            )
        return value

    def previous_count(self, tensordict: TensorDictBase) -> torch.Tensor:
        count = tensordict.get(self.count_key, None)
        if count is None:
            raise KeyError(
                f"{type(self).__name__}: {self.count_key!r} is missing from the input tensordict. "
                "Step from the output of env.reset() (or a step_mdp of the previous step)."
            )
        return count

    def end_episodes(self, next_tensordict: TensorDictBase, ended: torch.Tensor) -> None:
        """Set every key of :attr:`done_keys` where ``ended`` (``[*B, 1]`` bool)."""
        for key in self.done_keys:
            flag = next_tensordict.get(key)
            next_tensordict.set(key, flag | batch_view(ended, flag))

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        reset_count(tensordict, tensordict_reset, self.count_key)
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.count_key] = count_spec(
            observation_spec.shape, observation_spec.device
        )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return with_state_entry(
            input_spec, self.count_key, count_spec(input_spec.shape, input_spec.device)
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            f"{type(self).__name__} counts along an env's trajectory: it only works inside a "
            "TransformedEnv (step/reset), not on stored batches."
        )
