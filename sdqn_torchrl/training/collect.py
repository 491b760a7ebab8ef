"""Trajectory datasets: the states a trained policy visits, with its Q-values, stored on disk.

They feed the ANN-to-SNN stage (distillation labels, conversion rate, synops counting) and are
kept as a memory-mapped :class:`~tensordict.TensorDict` (``TensorDict.load_memmap`` reads one
back lazily), with the collection settings next to it in ``dataset.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sdqn_torchrl._io import atomic_write_json
from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.training.env_factory import make_env

__all__ = [
    "collect_trajectories",
    "dataset_settings",
    "extra_training_states",
    "load_trajectories",
    "load_split",
    "split_by_episode",
]


@torch.no_grad()
def collect_trajectories(
    cfg: Any,
    actor: torch.nn.Module,
    num_states: int,
    out_dir: str | Path | None = None,
    seed: int = 1,
    epsilon: float = 0.05,
    heldout_fraction: float | None = None,
    split_seed: int | None = None,
    dedup: bool | None = None,
) -> TensorDict:
    """Roll the greedy ``actor`` out in the training env and keep every agent's visited state.

    The env is the training env of ``cfg`` (collision allowance, shaping, encoder) on the
    ``collect`` job stream (:func:`~sdqn_torchrl.streams.stream_seed` of ``seed``): none of
    its jobs is a training, validation or test job. A small ``epsilon`` of random actions widens
    the visited set around the greedy path (the SNN must also act right where the ANN's own rare
    mistakes lead). Idle agents (no task) are dropped. With ``cfg.collect.shield`` the env runs
    behind the evaluation shield (a fleet policy then visits the states of its deployment; the
    recorded action stays the network's own).

    Every state carries the ``episode`` (one job of one warehouse, until its episode ends) it
    came from, and the dataset is split **by episode** (:func:`split_by_episode`): whole
    trajectories go to the training or the held-out side, so a held-out state is one the
    student never trained on unless another trajectory passed through it too. That natural
    overlap is measured (``heldout_in_train``) and printed; ``dedup`` drops those states from
    the held-out side.

    Args:
        cfg: the run's configuration.
        actor: a ``QValueActor`` writing ``("agents", "action")`` and ``("agents", "action_value")``.
        num_states: agent-states to collect.
        out_dir: if given, the dataset is memory-mapped there (``dataset.json`` records the
            collection settings and the split).
        seed: base seed of the collection's job stream.
        epsilon: probability of a random action.
        heldout_fraction: share of states (whole episodes) held out (default
            ``cfg.collect.heldout_fraction``).
        split_seed: seed of the episode split (default ``cfg.collect.split_seed``).
        dedup: drop held-out states that occur in the training split (default
            ``cfg.collect.dedup``).

    Returns:
        ``TensorDict`` ``[num_states]`` with ``observation`` (bool ``[C, H, W]``), ``q_values``
        (float ``[A]``), ``action`` (the teacher's greedy action), ``episode`` (int64) and
        ``split`` (int8: 0 train, 1 held out, 2 held out but dropped as a duplicate).
    """
    from sdqn_torchrl.streams import stream_seed

    collect = getattr(cfg, "collect", None)
    fraction = float(collect.heldout_fraction if heldout_fraction is None else heldout_fraction)
    split_seed = int(getattr(collect, "split_seed", 0) if split_seed is None else split_seed)
    dedup = bool(getattr(collect, "dedup", False) if dedup is None else dedup)
    n_envs = int(cfg.env.num_envs)
    shield = bool(getattr(collect, "shield", False))
    env = make_env(
        cfg, n_envs, seed=stream_seed("collect", seed), device=cfg.device, safety_filter=shield
    )
    gen = torch.Generator(device=cfg.device).manual_seed(seed)
    chunks, total = [], 0
    td = env.reset()
    episode = torch.arange(n_envs, device=cfg.device)
    next_episode = n_envs
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while total < num_states:
            td = actor(td)
            agents = td.get("agents")
            busy = agents.get("phase").squeeze(-1) != PHASE_IDLE
            ep = episode.unsqueeze(-1).expand(busy.shape)
            chunk = TensorDict(
                {
                    "observation": agents.get("observation")[busy].to(torch.bool),
                    "q_values": agents.get("action_value")[busy].float(),
                    "action": agents.get("action_value")[busy].argmax(-1),
                    "episode": ep[busy].cpu(),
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
            stepped, td = env.step_and_maybe_reset(td)
            # a warehouse whose episode ended was reset: its next states are a new episode
            ended = stepped.get(("next", "done")).reshape(n_envs, -1).any(-1)
            k = int(ended.sum())
            if k:
                episode = episode.masked_scatter(
                    ended, torch.arange(next_episode, next_episode + k, device=episode.device)
                )
                next_episode += k
    data = torch.cat(chunks)[:num_states]
    split, info = split_by_episode(data, fraction, split_seed, dedup=dedup)
    data.set("split", split)
    print(
        f"collect: {len(data)} states from {info['episodes']} episodes; held out "
        f"{info['heldout_states']} states of {len(info['heldout_episodes'])} episodes; "
        f"{info['heldout_in_train']} held-out states ({100 * info['heldout_in_train_fraction']:.2f}%) "
        f"also occur in the training split" + (" (dropped: dedup)" if dedup else "")
    )
    if out_dir is not None:
        out_dir = Path(out_dir)
        # dataset.json is the completion marker: gone while the states are (re)written, written
        # atomically after them, so a killed collection is never taken for a finished one
        (out_dir / "dataset.json").unlink(missing_ok=True)
        data.memmap_(out_dir / "states")
        settings = dataset_settings(cfg, num_states=len(data), seed=seed, epsilon=epsilon)
        settings["job_stream"] = {"stream": "collect", "env_seed": stream_seed("collect", seed)}
        settings["split"] = info
        atomic_write_json(out_dir / "dataset.json", settings)
    return data


def _state_keys(obs: torch.Tensor) -> np.ndarray:
    """A 64-bit fingerprint per state (bit-packed planes, hashed), for exact-duplicate tests."""
    bits = np.packbits(obs.reshape(obs.shape[0], -1).cpu().numpy().astype(bool), axis=1)
    pad = (-bits.shape[1]) % 8
    if pad:
        bits = np.pad(bits, ((0, 0), (0, pad)))
    words = bits.view(np.uint64)
    h = np.zeros(words.shape[0], dtype=np.uint64)
    with np.errstate(over="ignore"):
        for i in range(words.shape[1]):  # over 64-bit words of one state (24 on the paper map)
            h = (h ^ words[:, i]) * np.uint64(0x9E3779B97F4A7C15)
            h ^= h >> np.uint64(29)
    return h


def split_by_episode(
    data: TensorDict, fraction: float, seed: int, dedup: bool = False
) -> tuple[torch.Tensor, dict[str, Any]]:
    """Hold out whole episodes: ``(split [N] int8, info)`` for a dataset with an ``episode`` entry.

    Episodes are taken in a seeded random order until the held-out side has at least
    ``fraction`` of the states (at least one episode on each side). ``split`` is 0 for training
    states, 1 for held-out ones and 2 for held-out states that also occur (bit-identical) in the
    training split when ``dedup`` is set. ``info`` records fraction, seed, the held-out episode
    ids, the counts and ``heldout_in_train`` (the overlap, measured with or without ``dedup``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"observation": torch.rand(6, 1, 2, 2) < 0.5,
        ...                  "episode": torch.tensor([0, 0, 1, 1, 2, 2])}, [6])
        >>> split, info = split_by_episode(td, 0.3, seed=0)
        >>> int((split == 1).sum()), len(info["heldout_episodes"])
        (2, 1)
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"collect.heldout_fraction must be in (0, 1), got {fraction!r}")
    episodes = data.get("episode")
    ids, counts = torch.unique(episodes, return_counts=True)
    if ids.numel() < 2:
        raise ValueError(
            f"the collection holds {ids.numel()} episode(s): a by-episode split needs at least 2. "
            "Collect more states (collect.num_states) or more warehouses (env.num_envs)."
        )
    order = torch.randperm(ids.numel(), generator=torch.Generator().manual_seed(int(seed)))
    cum = counts[order].cumsum(0)
    take = int((cum < fraction * len(episodes)).sum()) + 1
    take = min(max(take, 1), ids.numel() - 1)
    heldout_ids = ids[order[:take]].sort().values
    heldout = torch.isin(episodes, heldout_ids)
    keys = _state_keys(data.get("observation"))
    held_np = heldout.numpy()
    in_train = np.isin(keys[held_np], keys[~held_np])
    split = heldout.to(torch.int8)
    if dedup:
        dup = torch.zeros_like(heldout)
        dup[heldout] = torch.from_numpy(in_train)
        split[dup] = 2
    n_held = int(heldout.sum())
    info = {
        "by": "episode",
        "heldout_fraction": float(fraction),
        "split_seed": int(seed),
        "dedup": bool(dedup),
        "episodes": int(ids.numel()),
        "heldout_episodes": heldout_ids.tolist(),
        "train_states": int((~heldout).sum()),
        "heldout_states": n_held - (int(in_train.sum()) if dedup else 0),
        "heldout_in_train": int(in_train.sum()),
        "heldout_in_train_fraction": float(in_train.mean()) if n_held else 0.0,
        "heldout_distinct": int(np.unique(keys[held_np]).size),
    }
    return split, info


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
        if not meta_file.is_file():
            raise ValueError(
                f"the trajectory dataset at {str(folder.parent)!r} has no dataset.json: its "
                "collection did not finish (dataset.json is written last). Delete the folder "
                "to collect it again."
            )
        recorded = json.loads(meta_file.read_text())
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


def load_split(
    path: str | Path,
    expect: dict[str, Any] | None = None,
    *,
    heldout_fraction: float,
    split_seed: int,
    dedup: bool = False,
) -> tuple[TensorDict, TensorDict]:
    """``(train, heldout)`` of a dataset, using the by-episode split recorded at collection.

    The split is never re-derived: a stage asking for another ``heldout_fraction`` /
    ``split_seed`` / ``dedup`` than the recorded one fails (it would measure on other states,
    possibly training ones), and so does a dataset without a recorded split (collected before
    splits were by episode: its held-out states were drawn by state index).
    """
    path = Path(path)
    data = load_trajectories(path, expect=expect)
    folder = path / "states" if (path / "states").exists() else path
    meta_file = folder.parent / "dataset.json"
    recorded = json.loads(meta_file.read_text()) if meta_file.exists() else {}
    info = recorded.get("split")
    if info is None or "split" not in data.keys():
        raise ValueError(
            f"the trajectory dataset at {str(folder.parent)!r} has no recorded by-episode split "
            "(it predates them: its held-out states were drawn by state index and many are "
            "copies of training states). Delete the folder (or point source= elsewhere) and "
            "collect again."
        )
    want = {"heldout_fraction": float(heldout_fraction), "split_seed": int(split_seed)}
    want["dedup"] = bool(dedup)
    wrong = {
        k: (info.get(k), v) for k, v in want.items() if _normalise(info.get(k)) != _normalise(v)
    }
    if wrong:
        detail = ", ".join(f"{k}: dataset {got!r} vs config {v!r}" for k, (got, v) in wrong.items())
        fix = " ".join(f"collect.{k}={got}" for k, (got, _) in wrong.items())
        raise ValueError(
            f"the trajectory dataset at {str(folder.parent)!r} was split with other settings "
            f"({detail}); its held-out states are fixed at collection. Pass {fix} to use its "
            "split, or delete the folder to collect a new one."
        )
    split = (
        data.get("split").as_tensor()
        if hasattr(data.get("split"), "as_tensor")
        else data.get("split")
    )
    split = torch.as_tensor(split)
    held_eps = torch.unique(torch.as_tensor(data.get("episode"))[split > 0]).tolist()
    if held_eps != list(info["heldout_episodes"]):
        raise ValueError(
            f"the split column of {str(folder)!r} does not match dataset.json's held-out episodes: "
            "the dataset was modified after collection; collect it again."
        )
    return data[split == 0], data[split == 1]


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
    import hashlib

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
