"""Networks (the paper's Q-network and baselines), planners and the spiking wrapper."""

from __future__ import annotations

from sdqn_torchrl.modules.planners import PLANNERS, ShortestPathPolicy, make_planner
from sdqn_torchrl.modules.qnet import (
    DuelingQNet,
    PaperActorNet,
    PaperQNet,
    PaperValueNet,
    kaiming_init_,
    paper_trunk,
)
from sdqn_torchrl.modules.snn import SpikingQNet, conversion_rate, to_spiking_policy

__all__ = [
    "DuelingQNet",
    "PIBTPolicy",
    "PLANNERS",
    "PaperActorNet",
    "PaperQNet",
    "PaperValueNet",
    "ShortestPathPolicy",
    "make_planner",
    "SpikingQNet",
    "TokenPassingPolicy",
    "conversion_rate",
    "to_spiking_policy",
    "kaiming_init_",
    "paper_trunk",
]


def __getattr__(name: str):
    # PIBTPolicy imports numba (its compiled kernel): loaded on first use only
    if name == "PIBTPolicy":
        from sdqn_torchrl.modules.pibt import PIBTPolicy

        return PIBTPolicy
    if name == "TokenPassingPolicy":  # numba too
        from sdqn_torchrl.modules.token_passing import TokenPassingPolicy

        return TokenPassingPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
