"""sdqn-torchrl: neuromorphic reinforcement learning for robotic mobile fulfillment systems.

Subpackages: :mod:`sdqn_torchrl.envs` (the warehouse simulator), :mod:`sdqn_torchrl.transforms`
(reusable TorchRL transforms), :mod:`sdqn_torchrl.modules` (networks, planners, spiking wrapper).
Importing the package registers the gymnasium id ``"sdqn_torchrl/RMFS-v0"``
(:mod:`sdqn_torchrl.gym_env`; the env module itself is imported only by ``gymnasium.make``).
"""

from __future__ import annotations

__version__ = "0.1.0"


def _register_gymnasium() -> None:
    # gymnasium 1.x loads no plugin entry points: registering on import is the supported way.
    # Only the id and a lazy entry-point string: torch and the env load on gymnasium.make.
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # gymnasium is a dependency; a broken install should not break torch use
        return
    if "sdqn_torchrl/RMFS-v0" not in registry:
        register(id="sdqn_torchrl/RMFS-v0", entry_point="sdqn_torchrl.gym_env:RMFSGymEnv")


_register_gymnasium()
