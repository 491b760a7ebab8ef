"""Collection rules for the whole tree (the package's docstring examples included)."""

from __future__ import annotations

import importlib.util

# The PettingZoo door is an optional extra: without PettingZoo its module cannot be imported,
# so its docstring examples are not collected (tests/envs/test_pettingzoo.py skips itself too).
collect_ignore = (
    [] if importlib.util.find_spec("pettingzoo") else ["sdqn_torchrl/envs/pettingzoo.py"]
)
