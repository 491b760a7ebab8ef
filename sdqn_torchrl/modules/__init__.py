"""Networks (the paper's Q-network and baselines) and planners (the spiking network: ``sdqn_torchrl.snn``)."""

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

__all__ = [
    "DuelingQNet",
    "PIBTPolicy",
    "PLANNERS",
    "PaperActorNet",
    "PaperQNet",
    "PaperValueNet",
    "ShortestPathPolicy",
    "make_planner",
    "TokenPassingPolicy",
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
