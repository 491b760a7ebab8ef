from __future__ import annotations

import ast
import inspect
import textwrap

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from sdqn_torchrl.envs import RMFSEnv, RowMergeTransformedEnv, row_merge
from sdqn_torchrl.transforms import BinaryMapEncoder, CollisionAllowance, DistanceShaping


def _env(cls):
    return cls(
        RMFSEnv("paper", num_agvs=3, batch_size=[6], seed=0),
        Compose(
            CollisionAllowance(1), DistanceShaping(), BinaryMapEncoder((16, 16), dtype=torch.bool)
        ),
    )


def test_row_merge_equals_torchrl_merge_under_partial_resets():
    check_env_specs(_env(RowMergeTransformedEnv))
    a, b = _env(TransformedEnv), _env(RowMergeTransformedEnv)
    torch.manual_seed(0)
    ta = a.rollout(60, break_when_any_done=False)
    torch.manual_seed(0)
    tb = b.rollout(60, break_when_any_done=False)
    assert ta["next", "done"].any()  # partial resets happened
    keys = set(ta.keys(True, True))
    assert keys == set(tb.keys(True, True))
    for key in keys:
        assert torch.equal(ta[key], tb[key]), key


def _body(function) -> list[str]:
    """The statements of a function as AST dumps (docstring and comments dropped)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(function)))
    body = tree.body[0].body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    return [ast.dump(statement) for statement in body]


def test_the_upstream_hook_is_the_body_the_override_copies():
    # RowMergeTransformedEnv overrides torchrl's private TransformedEnv._reset_proc_data with
    # the same body but the merge function; if torchrl changes that body, re-sync the override.
    ours = [
        s.replace("update_during_reset_rows", "_update_during_reset")
        for s in _body(RowMergeTransformedEnv._reset_proc_data)
    ]
    assert _body(TransformedEnv._reset_proc_data) == ours, (
        "torchrl's TransformedEnv._reset_proc_data changed: update "
        "sdqn_torchrl/envs/row_merge.py's override to the new body"
    )


def test_partial_reset_goes_through_the_overridden_hook(monkeypatch):
    # the hook torchrl's EnvBase.reset calls with the running data on a partial reset
    calls = []
    original = row_merge.update_during_reset_rows

    def spy(tensordict_reset, tensordict, reset_keys):
        calls.append(reset_keys)
        return original(tensordict_reset, tensordict, reset_keys)

    monkeypatch.setattr(row_merge, "update_during_reset_rows", spy)
    env = _env(RowMergeTransformedEnv)
    td = env.rollout(5, break_when_any_done=False)[..., -1]
    td = step_mdp(td)
    reset = torch.zeros(6, 1, dtype=torch.bool)
    reset[2] = True
    td.set("_reset", reset)
    out = env.reset(td.clone())
    assert calls, "EnvBase.reset no longer calls _reset_proc_data: the row merge is bypassed"
    kept = torch.arange(6) != 2
    position = ("agents", "position")
    assert torch.equal(out[position][kept], td[position][kept])  # untouched rows kept
    start = env.base_env.start_cells
    assert torch.equal(out[position][2], start)  # the reset row restarted
