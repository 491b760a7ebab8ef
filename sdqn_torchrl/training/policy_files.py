"""Trained policy files: which file of a run directory a stage reads, and loading it.

``sdqn-train`` writes ``policy_best.pt`` (selected on the validation jobs) and ``policy.pt`` (the
last weights), ``sdqn-distill`` writes ``student.pt``: each holds ``state_dict`` and the
network's ``architecture``. :func:`trained_policy_file` picks one of a run directory,
:func:`load_policy_weights` loads one into a network and :func:`load_qnet` rebuilds the network
a file holds for the configuration it runs under.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from sdqn_torchrl.modules import PaperActorNet, PaperQNet
from sdqn_torchrl.training.checkpointing import CheckpointMismatchError
from sdqn_torchrl.training.dqn import build_qnet
from sdqn_torchrl.training.env_factory import observation_channels

__all__ = [
    "SOURCE_CHECKPOINTS",
    "trained_policy_file",
    "trained_ann_path",
    "load_policy_weights",
    "load_qnet",
]


#: ``source_checkpoint`` value -> the file of a training run directory it names. sdqn-train
#: writes both: ``policy_best.pt`` (the weights of the best evaluation on the validation jobs,
#: keep-best) and ``policy.pt`` (the weights when the run ended). ``auto`` (the default) reads
#: ``policy_best.pt`` when the directory has it, else ``policy.pt`` (a directory that holds only a
#: ``policy.pt``: an archived results folder whose ``policy.pt`` links to the selected weights, a
#: copied teacher, a run of a trainer without keep-best).
SOURCE_CHECKPOINTS: dict[str, str] = {"best": "policy_best.pt", "last": "policy.pt"}


def trained_policy_file(
    run_dir: str | Path, choice: str = "auto", key: str = "source_checkpoint"
) -> Path:
    """The trained ANN of ``run_dir`` that ``choice`` (``auto`` | ``best`` | ``last``) names.

    ``best`` and ``last`` are strict: the named file must exist, else a
    :class:`FileNotFoundError` names it and ``key``. ``auto`` takes ``policy_best.pt`` when present,
    else ``policy.pt``. ``key`` is the config key the choice came from (for the messages).

    Examples:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "policy.pt").write_bytes(b""), (d / "policy_best.pt").write_bytes(b"")
        >>> trained_policy_file(d).name, trained_policy_file(d, "last").name
        ('policy_best.pt', 'policy.pt')
    """
    run_dir = Path(run_dir)
    choice = str(choice)
    if choice not in ("auto", *SOURCE_CHECKPOINTS):
        raise ValueError(
            f"{key} must be 'auto', 'best' or 'last', got {choice!r} (best: policy_best.pt, the "
            "weights selected on the validation jobs; last: policy.pt, the weights at the end of "
            "training; auto: policy_best.pt when the run has it, else policy.pt)"
        )
    if choice == "auto":
        best = run_dir / SOURCE_CHECKPOINTS["best"]
        path = best if best.is_file() else run_dir / SOURCE_CHECKPOINTS["last"]
        if not path.is_file():
            raise FileNotFoundError(
                f"{str(path)!r} does not exist: run the stage that writes it first (sdqn-train "
                f"writes policy.pt and the validation-selected policy_best.pt; {key}=auto reads "
                f"policy_best.pt when present, else policy.pt), or point source= at a run directory"
            )
        return path
    path = run_dir / SOURCE_CHECKPOINTS[choice]
    if not path.is_file():
        other = "last" if choice == "best" else "best"
        raise FileNotFoundError(
            f"{key}={choice} reads {str(path)!r}, which does not exist. sdqn-train writes "
            f"policy_best.pt (the validation-selected weights, {key}=best) and policy.pt (the "
            f"last weights, {key}=last); use {key}={other} or {key}=auto (policy_best.pt when "
            "present, else policy.pt), or point source= at a run directory that has the file"
        )
    return path


def _read_policy_file(path: Path, key: str | None) -> dict:
    """The payload of a policy file: ``{"state_dict", "architecture"?, ...}``; a clear error for
    a missing, unreadable or foreign file (naming ``key``, the config key it came from)."""
    where = f"{key}={str(path)!r}" if key else repr(str(path))
    if not path.is_file():
        hint = (
            "give a policy file written by sdqn-train (policy_best.pt: selected on the validation "
            "jobs; policy.pt: the last weights) or its run directory"
            if key
            else "run the stage that writes it first (train writes policy.pt, distill writes "
            "student.pt), or point source= at a run directory"
        )
        raise FileNotFoundError(f"{where} does not exist: {hint}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointMismatchError(f"{where}: cannot read policy weights: {err}") from err
    if not isinstance(payload, dict) or "state_dict" not in payload:
        raise CheckpointMismatchError(
            f"{where} is not a policy file written by sdqn-torchrl (no 'state_dict'; a training "
            "checkpoint directory is resumed with resume=, not loaded as weights)"
        )
    return payload


def _load_checked(
    net: nn.Module, path: Path, payload: dict, key: str | None, ignore: tuple[str, ...] = ()
) -> None:
    """Load ``payload`` into ``net`` if the file's architecture is ``net``'s (but ``ignore``)."""
    expected = net.architecture() if hasattr(net, "architecture") else None
    saved = payload.get("architecture")
    if expected is not None and saved is not None:
        diffs = [
            f"{k}: file {saved.get(k)!r} vs network {v!r}"
            for k, v in expected.items()
            if k not in ignore and saved.get(k) != v
        ]
        if diffs:
            where = f"{key}: {str(path)!r}" if key else repr(str(path))
            raise CheckpointMismatchError(
                f"{where} holds a different network: {'; '.join(diffs)}. Use the configuration "
                "it was trained with (its run's config.json: e.g. the encoder.* planes set "
                "in_channels, env.num_actions the actions)"
            )
    net.load_state_dict(payload["state_dict"])


def load_policy_weights(
    path: str | Path, net: nn.Module, choice: str = "auto", key: str = "algo.init_from"
) -> Path:
    """Load a policy file (written by :func:`~sdqn_torchrl.training.train_dqn`) into ``net``.

    ``path`` is a file, or a run directory (its file of :func:`trained_policy_file` with
    ``choice``). A missing file, a file that is no policy, or one of another architecture fails
    with a message that names ``key`` (the config key ``path`` came from). Returns the file read.
    """
    path = Path(path)
    if path.is_dir():
        path = trained_policy_file(path, choice)
    _load_checked(net, path, _read_policy_file(path, key), key)
    return path


def load_qnet(cfg: Any, path: str | Path) -> nn.Module:
    """Rebuild the Q-network of a ``policy.pt`` / ``student.pt`` for the configuration ``cfg``.

    The network has ``cfg``'s observation planes and actions, the file's class and bias (a
    bias-free student loads under the teacher's ``model.bias=true``) and the layout's grid (a
    grid other than the file's needs ``model.grid_transfer=true``). A file of another
    architecture fails naming what differs. A PPO actor (``PaperActorNet``, the ``policy.pt``
    of ``algo=ppo|ippo|mappo``) loads as itself: its logits are the values its greedy policy
    and a shield's preference order rank the moves by. Returns it on ``cfg.device`` in eval
    mode.
    """
    path = Path(path)
    payload = _read_policy_file(path, None)
    arch = payload.get("architecture") or {}
    grid = _grid_for(cfg, path, tuple(arch.get("grid_shape", (16, 16))))
    channels, actions = observation_channels(cfg), cfg.env.num_actions
    if arch.get("class") in ("PaperQNet", "PaperActorNet"):
        cls = PaperActorNet if arch["class"] == "PaperActorNet" else PaperQNet
        net = cls(channels, actions, grid, bias=arch["bias"])
    else:
        net = build_qnet(cfg, channels, actions, grid)
    # the grid was checked by _grid_for (the weights do not depend on it)
    _load_checked(net, path, payload, None, ignore=("grid_shape",))
    return net.to(cfg.device).eval()


def trained_ann_path(cfg: Any, run_dir: str | Path) -> Path:
    """The trained ANN every stage reads from ``run_dir``, as ``cfg.source_checkpoint`` says.

    ``auto`` (default): ``policy_best.pt`` (the weights selected on the validation jobs) when
    the run has it, else ``policy.pt``; ``best`` / ``last``: exactly ``policy_best.pt`` /
    ``policy.pt``, a clear error when the file is missing (see
    :func:`trained_policy_file`).
    """
    return trained_policy_file(run_dir, getattr(cfg, "source_checkpoint", "auto"))


def _grid_for(cfg: Any, path: Path, file_grid: tuple[int, ...]) -> tuple[int, int]:
    """The grid to build a saved network on: its own, or with ``model.grid_transfer`` the
    layout's (the paper network's weights do not depend on the grid: its last pooling averages
    over ``(H/4, W/4)``, and its two last layers are 1x1 convolutions)."""
    from sdqn_torchrl.envs.layout import WarehouseLayout

    grid = tuple(int(v) for v in WarehouseLayout.load(cfg.env.layout).shape)
    file_grid = tuple(int(v) for v in file_grid)
    if file_grid == grid:
        return grid
    if not getattr(cfg.model, "grid_transfer", False):
        raise CheckpointMismatchError(
            f"{str(path)!r} was trained on a {file_grid[0]}x{file_grid[1]} grid, but the layout "
            f"{cfg.env.layout!r} is {grid[0]}x{grid[1]}. Use the layout it was trained on, or "
            "pass model.grid_transfer=true to run the same weights on this grid (a transfer: "
            "its last pooling then averages over a larger map it never saw)"
        )
    return grid
