"""The specs of :class:`~sdqn_torchrl.envs.RMFSEnv` (unbatched; torchrl adds the batch)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["rmfs_specs"]


def rmfs_specs(
    shape: Sequence[int],
    num_agvs: int,
    num_pods: int,
    num_actions: int,
    device: torch.device,
) -> tuple[Composite, Composite, Composite, Composite]:
    """``(observation, action, reward, done)`` specs of one warehouse (keys: the env's docstring).

    Examples:
        >>> obs, action, reward, done = rmfs_specs((16, 16), 2, 100, 5, torch.device("cpu"))
        >>> obs["agents", "phase"].shape, action["agents", "action"].n
        (torch.Size([2, 1]), 5)
    """
    height, width = shape
    agents, dev = num_agvs, device
    high = torch.tensor([height - 1, width - 1], dtype=torch.int64).expand(agents, 2)

    def cell_spec() -> Bounded:
        return Bounded(
            low=torch.zeros(agents, 2, dtype=torch.int64),
            high=high.clone(),
            shape=(agents, 2),
            dtype=torch.int64,
            device=dev,
        )

    def flag(shape=(agents, 1)) -> Binary:
        return Binary(n=shape[-1], shape=shape, dtype=torch.bool, device=dev)

    observation = Composite(
        agents=Composite(
            position=cell_spec(),
            last_position=cell_spec(),
            target=cell_spec(),
            loaded=flag(),
            phase=Bounded(0, PHASE_IDLE, shape=(agents, 1), dtype=torch.int64, device=dev),
            action_mask=flag((agents, 5)),
            collision=flag(),
            goal_reached=flag(),
            shape=(agents,),
            device=dev,
        ),
        pod_map=flag((height, width)),
        pods_returned=Bounded(0, num_pods, shape=(1,), dtype=torch.int64, device=dev),
        job_steps=Unbounded(shape=(1,), dtype=torch.int64, device=dev),
        device=dev,
    )
    action = Composite(
        agents=Composite(
            action=Categorical(num_actions, shape=(agents,), dtype=torch.int64, device=dev),
            shape=(agents,),
            device=dev,
        ),
        device=dev,
    )
    reward = Composite(
        agents=Composite(
            reward=Unbounded(shape=(agents, 1), dtype=torch.float32, device=dev),
            shape=(agents,),
            device=dev,
        ),
        device=dev,
    )
    bool_flag = lambda shape: Categorical(2, shape=shape, dtype=torch.bool, device=dev)  # noqa: E731
    done = Composite(
        done=bool_flag((1,)),
        terminated=bool_flag((1,)),
        truncated=bool_flag((1,)),
        agents=Composite(
            done=bool_flag((agents, 1)),
            terminated=bool_flag((agents, 1)),
            shape=(agents,),
            device=dev,
        ),
        device=dev,
    )
    return observation, action, reward, done
