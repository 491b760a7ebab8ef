"""Watch a policy drive: run it on one job and draw every step with its legend (``sdqn-rollout``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from sdqn_torchrl.envs.render import render_annotated_frame

__all__ = ["Animation", "animate_policy"]


@dataclass
class Animation:
    """Frames of :func:`animate_policy` and the job's counters at its last step.

    Attributes:
        frames: ``uint8 [H, W, 3]`` images, the initial state first.
        steps: env steps simulated.
        pods_returned / num_pods: the job's progress.
        collisions: blocked moves.
        safety_overrides: actions the safety filter replaced (0 without a filter).
        done: the episode ended (job finished or truncated) within ``steps``.
    """

    frames: list[np.ndarray] = field(default_factory=list)
    steps: int = 0
    pods_returned: int = 0
    num_pods: int = 0
    collisions: int = 0
    safety_overrides: int = 0
    done: bool = False

    def summary(self) -> dict:
        """Counters as a dict (no frames)."""
        return {
            "steps": self.steps,
            "pods_returned": self.pods_returned,
            "completion_degree": self.pods_returned / max(self.num_pods, 1),
            "collisions": self.collisions,
            "safety_overrides": self.safety_overrides,
            "done": self.done,
            "frames": len(self.frames),
        }


@torch.no_grad()
def animate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    steps: int,
    *,
    every: int = 1,
    title: str = "",
    cell_pixels: int | None = None,
    env_index: int = 0,
) -> Animation:
    """Run ``policy`` greedily on ``env`` for ``steps`` steps (or until done) and draw them.

    Works on any :class:`~sdqn_torchrl.envs.RMFSEnv`, alone or inside a ``TransformedEnv``
    (with a :class:`~sdqn_torchrl.transforms.SafetyFilter`, the AGVs it overrode in a step are
    crossed in the next frame). Frames come from
    :func:`~sdqn_torchrl.envs.render.render_annotated_frame`.

    Args:
        env: the env (the job is its next reset; seed it first for a given job).
        policy: a module writing ``("agents", "action")``.
        steps: step budget.
        every: draw every ``every``-th step (and always the last one).
        title: the panel's first line.
        cell_pixels: pixels per cell (default: frames of at least 512 px).
        env_index: which warehouse of a batched env to draw.

    Returns:
        :class:`Animation`.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> from sdqn_torchrl.modules import ShortestPathPolicy
        >>> env = RMFSEnv("paper", num_agvs=2, seed=0)
        >>> anim = animate_policy(env, ShortestPathPolicy(env.layout), steps=5)
        >>> len(anim.frames), anim.frames[0].shape, anim.collisions
        (6, (512, 792, 3), 0)
    """
    if steps < 0 or every < 1:
        raise ValueError(f"steps must be >= 0 and every >= 1, got steps={steps}, every={every}")
    base = env.base_env if hasattr(env, "base_env") else env
    layout = base.layout
    anim = Animation(num_pods=layout.num_pods)
    td = env.reset()
    batched = bool(td.batch_size)

    def pick(t):
        return t[env_index] if batched else t

    overrides = None

    def draw(state) -> None:
        state = pick(state)
        anim.frames.append(
            render_annotated_frame(
                layout,
                state.get(("agents", "position")),
                state.get(("agents", "target")),
                state.get(("agents", "loaded")),
                state.get("pod_map"),
                phase=state.get(("agents", "phase")),
                overrides=overrides,
                step=anim.steps,
                pods_returned=anim.pods_returned,
                collisions=anim.collisions,
                override_count=anim.safety_overrides,
                title=title,
                cell_pixels=cell_pixels,
            )
        )

    draw(td)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for t in range(steps):
            td = env.step(policy(td))
            nxt = pick(td.get("next"))
            anim.steps += 1
            anim.collisions += int(nxt.get(("agents", "collision")).sum())
            anim.pods_returned = int(nxt.get("pods_returned").item())
            if "safety_overrides" in nxt.keys():
                anim.safety_overrides = int(nxt.get("safety_overrides").item())
            key = ("agents", "safety_override")
            overrides = nxt.get(key).reshape(-1) if key in nxt.keys(True) else None
            anim.done = bool(nxt.get("done").any())
            if anim.done or t == steps - 1 or (t + 1) % every == 0:
                draw(td.get("next"))
            if anim.done:
                break
            td = step_mdp(td, exclude_action=True)
    return anim
