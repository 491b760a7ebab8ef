"""The RMFS warehouse: layouts, the batched multi-agent TorchRL env and its rendering."""

from __future__ import annotations

# the task phases live low in the package (transforms read them too); this is their public home
from sdqn_torchrl._phases import PHASE_IDLE, PHASE_RETURN, PHASE_TO_POD, PHASE_TO_STATION
from sdqn_torchrl.envs.layout import AISLE, LEGEND, POD, STATION, WALL, LayoutError, WarehouseLayout
from sdqn_torchrl.envs.render import render_frame, write_gif
from sdqn_torchrl.envs.rmfs import RMFSEnv
from sdqn_torchrl.envs.row_merge import RowMergeTransformedEnv

__all__ = [
    "AISLE",
    "LEGEND",
    "POD",
    "STATION",
    "WALL",
    "LayoutError",
    "WarehouseLayout",
    "RMFSEnv",
    "RowMergeTransformedEnv",
    "PHASE_TO_POD",
    "PHASE_TO_STATION",
    "PHASE_RETURN",
    "PHASE_IDLE",
    "render_frame",
    "write_gif",
]
