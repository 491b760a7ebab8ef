"""A ``TransformedEnv`` with a row-wise partial-reset merge (fast collision-limited training)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, is_tensor_collection
from torchrl.envs import TransformedEnv

__all__ = ["RowMergeTransformedEnv"]


def _merge_rows(node: TensorDictBase, node_reset: TensorDictBase, rows: torch.Tensor, ndim: int):
    """``node <- where(~reset, node, node_reset)`` (missing entries padded with 0), in place.

    ``rows``: flat indices over the ``ndim`` leading batch dims of the entries being reset.
    Writes out-of-place ``index_copy`` results (a copy of each entry plus the reset rows) instead
    of a ``torch.where`` over every value.
    """
    keys = list(node.keys()) + [k for k in node_reset.keys() if k not in node.keys()]
    for key in keys:
        old, new = node._get_str(key, None), node_reset._get_str(key, None)
        if is_tensor_collection(old) or is_tensor_collection(new):
            old = new.empty() if old is None else old
            new = old.empty() if new is None else new
            value = _merge_rows(old, new, rows, ndim)
        elif new is None:
            value = old.flatten(0, ndim - 1).index_fill(0, rows, 0).view(old.shape)
        elif old is None or old.dtype != new.dtype:
            # the rare cases torch.where handles with padding / type promotion
            mask = torch.zeros(new.shape[:ndim].numel(), dtype=torch.bool, device=new.device)
            mask = mask.index_fill(0, rows, True).view(*new.shape[:ndim], *[1] * (new.ndim - ndim))
            value = torch.where(mask, new, 0 if old is None else old)
        else:
            flat_new = new.flatten(0, ndim - 1).index_select(0, rows)
            value = old.flatten(0, ndim - 1).index_copy(0, rows, flat_new).view(old.shape)
        node._set_str(key, value, inplace=False, validated=True, non_blocking=False)
    return node


def update_during_reset_rows(tensordict_reset, tensordict, reset_keys):
    """``torchrl.envs.utils._update_during_reset`` with a row-wise merge for partial resets."""
    if not reset_keys:
        return tensordict.update(tensordict_reset)
    roots = set()
    for reset_key in reset_keys:
        if isinstance(reset_key, tuple):
            node_key = reset_key[:-1]
            node_reset, node = tensordict_reset.get(node_key), tensordict.get(node_key)
            reset_key_tuple = reset_key
        else:
            node_reset, node = tensordict_reset.exclude(reset_key), tensordict
            reset_key_tuple = (reset_key,)
        reset = tensordict.pop(reset_key, None)
        root = () if isinstance(reset_key, str) else reset_key[:-1]
        processed = any(reset_key_tuple[: len(x)] == x for x in roots)
        roots.add(root)
        if processed:
            continue
        if reset is None or reset.all():
            node.update(node_reset, update_batch_size=True)
        else:
            if reset.ndim > node.ndim:
                reset = reset.flatten(node.ndim, reset.ndim - 1).any(-1)
            rows = reset.reshape(node.shape).flatten().nonzero().squeeze(-1)
            _merge_rows(node, node_reset, rows, node.ndim)
    return tensordict


class RowMergeTransformedEnv(TransformedEnv):
    """A ``TransformedEnv`` whose partial-reset merge only writes the reset rows.

    torchrl 0.15 merges a partial reset's output into the running data with a ``torch.where``
    over every entry (``torchrl.envs.utils._update_during_reset``). With a collision limit some
    warehouse of a large batch resets on almost every step, and the merge of the observation
    planes then dominates the step (~30 ms at N=1024, A=8). This subclass copies only the reset
    rows (``index_copy``); its outputs are identical to ``TransformedEnv``'s.

    Examples:
        >>> from torchrl.envs import Compose
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> from sdqn_torchrl.transforms import CollisionAllowance
        >>> env = RowMergeTransformedEnv(RMFSEnv(batch_size=[4], seed=0), Compose(CollisionAllowance(0)))
        >>> env.rollout(5, break_when_any_done=False).batch_size
        torch.Size([4, 5])
    """

    # Why a private hook: torchrl 0.15's ``EnvBase.reset`` hands a reset's output to
    # ``_reset_proc_data(tensordict, tensordict_reset)``, and ``TransformedEnv``'s version is
    # ``_reset_check_done`` + ``_update_during_reset`` and nothing else; there is no public way to
    # replace the merge. This override is that body with the row-wise merge. torchrl is pinned to
    # 0.15.* (pyproject.toml), and tests/envs/test_row_merge.py pins the rest: reset calls the
    # hook on partial resets, the upstream body is still the one copied here (compared as an AST),
    # and the outputs equal TransformedEnv's. If torchrl changes the hook, those tests fail.
    def _reset_proc_data(self, tensordict, tensordict_reset):
        self._reset_check_done(tensordict, tensordict_reset)
        if tensordict is not None:
            tensordict_reset = update_during_reset_rows(
                tensordict_reset, tensordict, self.reset_keys
            )
        return tensordict_reset
