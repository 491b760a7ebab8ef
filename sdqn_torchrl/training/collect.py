"""Trajectory datasets: the states a trained policy visits, with its Q-values, stored on disk.

They feed the ANN-to-SNN stage (distillation labels, conversion rate, synops counting) and are
kept as a memory-mapped :class:`~tensordict.TensorDict` (``TensorDict.load_memmap`` reads one
back lazily), with the collection settings next to it in ``dataset.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sdqn_torchrl.training.env_factory import make_env

__all__ = ["collect_trajectories", "dataset_settings", "load_trajectories"]


@torch.no_grad()
def collect_trajectories(
    cfg: Any,
    actor: torch.nn.Module,
    num_states: int,
    out_dir: str | Path | None = None,
    seed: int = 1,
    epsilon: float = 0.05,
) -> TensorDict:
    """Roll the greedy ``actor`` out in the training env and keep every agent's visited state.

    The env is the training env of ``cfg`` (collision allowance, shaping, encoder), behind the
    evaluation shield with ``cfg.collect.shield`` (a fleet policy then visits the states of its
    deployment; the recorded action stays the network's own). A small
    ``epsilon`` of random actions widens the visited set around the greedy path (the SNN must also
    act right where the ANN's own rare mistakes lead). Idle agents (no task) are dropped.

    Args:
        cfg: the run's configuration.
        actor: a ``QValueActor`` writing ``("agents", "action")`` and ``("agents", "action_value")``.
        num_states: agent-states to collect.
        out_dir: if given, the dataset is memory-mapped there (``dataset.json`` records the
            collection settings).
        seed: env seed of the collection (use one the training and evaluation did not).
        epsilon: probability of a random action.

    Returns:
        ``TensorDict`` ``[num_states]`` with ``observation`` (bool ``[C, H, W]``), ``q_values``
        (float ``[A]``) and ``action`` (the teacher's greedy action).
    """
    shield = bool(getattr(cfg.collect, "shield", False))
    env = make_env(cfg, cfg.env.num_envs, seed=seed, device=cfg.device, safety_filter=shield)
    gen = torch.Generator(device=cfg.device).manual_seed(seed)
    chunks, total = [], 0
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while total < num_states:
            td = actor(td)
            agents = td.get("agents")
            busy = agents.get("phase").squeeze(-1) != 3
            chunk = TensorDict(
                {
                    "observation": agents.get("observation")[busy].to(torch.bool),
                    "q_values": agents.get("action_value")[busy].float(),
                    "action": agents.get("action_value")[busy].argmax(-1),
                },
                batch_size=[int(busy.sum())],
            )
            chunks.append(chunk)
            total += chunk.batch_size[0]
            action = agents.get("action")
            noise = torch.rand(action.shape, generator=gen, device=action.device) < epsilon
            random_action = torch.randint(
                cfg.env.num_actions, action.shape, generator=gen, device=action.device
            )
            agents.set("action", torch.where(noise, random_action, action))
            _, td = env.step_and_maybe_reset(td)
    data = torch.cat(chunks)[:num_states]
    if out_dir is not None:
        out_dir = Path(out_dir)
        data.memmap_(out_dir / "states")
        settings = dataset_settings(cfg, num_states=len(data), seed=seed, epsilon=epsilon)
        (out_dir / "dataset.json").write_text(json.dumps(settings, indent=2))
    return data


def dataset_settings(
    cfg: Any, num_states: int | None = None, seed: int | None = None, epsilon: float | None = None
) -> dict[str, Any]:
    """The settings ``dataset.json`` records for a collection made under ``cfg``.

    ``num_states`` / ``seed`` / ``epsilon`` default to ``cfg.collect``'s.
    """
    return {
        "num_states": int(cfg.collect.num_states if num_states is None else num_states),
        "seed": int(cfg.collect.seed if seed is None else seed),
        "epsilon": float(cfg.collect.epsilon if epsilon is None else epsilon),
        "layout": cfg.env.layout,
        "num_agvs": int(cfg.env.num_agvs),
        "channels": list(cfg.encoder.channels),
        "pod_map": bool(cfg.encoder.pod_map),
        "shield": cfg.eval.safety_fallback if getattr(cfg.collect, "shield", False) else "none",
    }


def load_trajectories(path: str | Path, expect: dict[str, Any] | None = None) -> TensorDict:
    """Read a dataset written by :func:`collect_trajectories` (its folder).

    Args:
        path: the dataset folder (``out_dir`` of the collection).
        expect: settings the dataset must have been collected with (e.g.
            :func:`dataset_settings` of the current config). A dataset collected differently
            raises instead of being silently reused: its held-out split, labels and
            observation channels would not be the ones the config describes.
    """
    path = Path(path)
    folder = path / "states" if (path / "states").exists() else path
    if not folder.exists():
        raise FileNotFoundError(
            f"no trajectory dataset at {str(path)!r}: run the collect stage (sdqn-pipeline) first"
        )
    if expect is not None:
        meta_file = folder.parent / "dataset.json"
        recorded = json.loads(meta_file.read_text()) if meta_file.exists() else {}
        wrong = {
            key: (recorded.get(key), want)
            for key, want in expect.items()
            if key in recorded and _normalise(recorded[key]) != _normalise(want)
        }
        if wrong:
            detail = ", ".join(
                f"{key}: dataset {got!r} vs config {want!r}" for key, (got, want) in wrong.items()
            )
            fix = " ".join(
                f"collect.{key}={got}" for key, (got, _) in wrong.items() if key in _COLLECT_KEYS
            )
            raise ValueError(
                f"the trajectory dataset at {str(folder.parent)!r} was collected with other "
                f"settings ({detail}). Pass the dataset's settings ({fix or 'its env/encoder'}) "
                "to reuse it, or delete the folder to collect a new one."
            )
    return TensorDict.load_memmap(folder)


_COLLECT_KEYS = ("num_states", "seed", "epsilon")


def _normalise(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    if isinstance(value, float):
        return round(value, 12)
    return value
