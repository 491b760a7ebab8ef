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
    "PLANNERS",
    "PaperActorNet",
    "PaperQNet",
    "PaperValueNet",
    "ShortestPathPolicy",
    "make_planner",
    "SpikingQNet",
    "conversion_rate",
    "to_spiking_policy",
    "kaiming_init_",
    "paper_trunk",
]
