"""More distillation states: other collections of the same teacher, on other job streams."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from sdqn_torchrl.training.collect import dataset_settings, load_trajectories

__all__ = ["extra_training_states"]


def _dataset_folder(path: str | Path) -> Path:
    """The trajectories folder of a run directory, or ``path`` itself."""
    path = Path(path)
    return path / "trajectories" if (path / "trajectories" / "dataset.json").exists() else path


@torch.no_grad()
def extra_training_states(
    cfg: Any,
    paths: list[str | Path],
    train: TensorDict,
    teacher: torch.nn.Module,
    *,
    check_states: int = 256,
) -> tuple[TensorDict, list[dict[str, Any]]]:
    """``train`` plus every state of other collections of the same teacher, and their records.

    More distillation data without touching the run's held-out episodes: each path is a
    dataset (or a run directory holding ``trajectories/``) that :func:`collect_trajectories`
    wrote under the same env, encoder and shield settings but another ``collect.seed``, i.e.
    another job stream, so none of its episodes is one of the run's held-out ones. All of its
    states (both sides of its own split) join the training side; its episode ids are shifted
    past the ones already present, so a by-episode internal split keeps them whole.

    Refused, naming the path: a dataset collected with other settings, one on the run's own
    job stream (or listed twice), and one whose stored Q-values are not this teacher's (its
    first ``check_states`` states are re-evaluated; another network's labels would be silently
    mixed in).

    Args:
        cfg: the run's configuration (``collect.seed``: the run's own stream).
        paths: the extra datasets.
        train: the run's training split (``observation``, ``q_values``, ``episode``).
        teacher: the run's teacher Q-network.
        check_states: states per dataset whose Q-values are recomputed.

    Returns:
        ``(train, records)``: the concatenated training states (in memory) and, per extra
        dataset, its folder, collection seed, state count and ``dataset.json`` SHA-256.
    """
    keys = ("observation", "q_values", "episode")
    parts = [train.select(*keys).to_tensordict()]
    settings = dataset_settings(cfg)
    for key in ("num_states", "seed"):
        settings.pop(key)
    seen = {int(cfg.collect.seed): "this run's own collection"}
    next_episode = int(parts[0]["episode"].max()) + 1 if len(parts[0]) else 0
    records = []
    device = next((p.device for p in teacher.parameters()), torch.device("cpu"))
    for path in paths:
        folder = _dataset_folder(path)
        meta_file = folder / "dataset.json"
        if not meta_file.is_file():
            raise FileNotFoundError(
                f"distill.extra_trajectories: no finished trajectory dataset at {str(path)!r} "
                "(no dataset.json): collect it first (sdqn-distill distill.enabled=false "
                "collect.seed=<another seed> source=<its run directory>)"
            )
        meta = json.loads(meta_file.read_text())
        seed = int(meta.get("seed", -1))
        if seed in seen:
            raise ValueError(
                f"distill.extra_trajectories: {str(path)!r} was collected with collect.seed={seed}, "
                f"the job stream of {seen[seed]}: its episodes could be held-out ones or "
                "duplicates. Collect the extra states with another collect.seed."
            )
        seen[seed] = str(path)
        data = load_trajectories(folder, expect=settings)
        n = min(int(check_states), len(data))
        if n:
            obs = data["observation"][:n].to(device, torch.get_default_dtype())
            stored = data["q_values"][:n].float()
            mine = teacher.eval()(obs).float().cpu()
            if not torch.allclose(mine, stored, rtol=1e-2, atol=1e-2):
                gap = float((mine - stored).abs().max())
                raise ValueError(
                    f"distill.extra_trajectories: the Q-values stored in {str(path)!r} are not "
                    f"this run's teacher's (max difference {gap:.3g} on its first {n} states): "
                    "it was collected with another policy. Collect it with this run's policy."
                )
        part = data.select(*keys).to_tensordict()
        episode = part["episode"]
        ids, inverse = torch.unique(episode, return_inverse=True)
        part.set("episode", inverse + next_episode)
        next_episode += int(ids.numel())
        parts.append(part)
        records.append(
            {
                "folder": str(folder),
                "collect_seed": seed,
                "states": len(part),
                "episodes": int(ids.numel()),
                "dataset_json_sha256": hashlib.sha256(meta_file.read_bytes()).hexdigest(),
            }
        )
    return torch.cat(parts), records
