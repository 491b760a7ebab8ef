"""An AGV's task phases, the values of ``RMFSEnv``'s ``("agents", "phase")`` entry.

Pure constants, no imports: the env sets them, and the planners, shields, encoders, evaluation and
training code read them (``transforms`` may import no other part of the package but these low
modules, like ``_moves``). Public home: :mod:`sdqn_torchrl.envs`.

An AGV with a task goes to its pod (0), carries it to a station (1), returns it (2); without a
task it is idle (3) and its target is its own cell.

Examples:
    >>> import torch
    >>> phase = torch.tensor([PHASE_TO_POD, PHASE_IDLE])
    >>> (phase != PHASE_IDLE).tolist()  # busy agents
    [True, False]
"""

from __future__ import annotations

__all__ = ["PHASE_IDLE", "PHASE_NAMES", "PHASE_RETURN", "PHASE_TO_POD", "PHASE_TO_STATION"]

PHASE_TO_POD, PHASE_TO_STATION, PHASE_RETURN, PHASE_IDLE = 0, 1, 2, 3
#: A short name per phase, indexed by its value (legends, logs).
PHASE_NAMES = ("to pod", "to station", "returning pod", "idle")
