"""A run directory knows its config: the stages that read a run start from its ``config.json``.

Every training run writes the whole resolved configuration to ``<run dir>/config.json``. The
stages that read a run (``sdqn-distill``, ``sdqn-convert``, ``sdqn-eval``, ``sdqn-export``,
``sdqn-rollout`` with a network policy and ``sdqn-pipeline source=<trained run>``) pass it to
:func:`compose_run_config` before they load anything, so a user never repeats the encoder / env
overrides the network was trained with. Three kinds of keys:

* **Taken from the run** (:data:`RUN_SECTIONS` and :data:`RUN_KEYS`): ``env.*``, ``collision.*``,
  ``stall.*``, ``shaping.*``, ``encoder.*``, ``model.*``, ``eval.*`` and the training shield with
  its reward terms (``algo.shield``, ``algo.shield_action``, ``algo.step_cost``,
  ``algo.override_penalty``). The run's values replace the defaults *and* the experiment preset
  (a preset may have changed since the run); a key given on the command line wins. A group
  choice (``env=large``, ``model=dueling_qnet``, ``algo=ppo``) counts as giving every key of
  its section.
* **Fixed by the network** (:data:`NETWORK_KEYS`): ``encoder.*`` (the input planes),
  ``env.num_actions`` (one output per action) and ``model.name`` / ``model.bias`` /
  ``model.init`` (the architecture). A command-line value other than the run's cannot work
  (the network would get the wrong input or have the wrong outputs): it is an error naming the
  key, the run's value and the fix.
* **The invocation's own** (:data:`INVOCATION_KEYS`, never taken from the run): ``eval.shields``
  and ``eval.output_suffix`` (what this command evaluates and where it writes it),
  ``eval.threads`` (this machine), ``eval.seed`` (removed), ``model.grid_transfer`` (a permission
  to run the weights on another grid, not a property of the network).

Why the other run keys may differ on the command line: one network is shared by every AGV and
sees the others through its planes, so ``env.num_agvs`` is the fleet-size transfer; another
``env.layout`` of the network's grid size runs as it is (another size needs
``model.grid_transfer=true``, checked when the weights are loaded); the env's rewards, episode
caps and station rule, ``collision.*``, ``stall.*``, ``shaping.*`` and the ``algo`` keys are
training-time rules that no stage after training feeds into the network (evaluation turns the
collision limit and shaping off); ``eval.*`` are the evaluation's jobs, caps and shields. The
stage settings ``collect.*``, ``distill.*``, ``convert.*``, ``export.*``, ``rollout.*`` stay the
command line's and its preset's: they describe what this stage does, not the trained network
(the dataset's own ``dataset.json`` and ``snn.json`` are checked against them as before).

A run without ``config.json`` (written before runs recorded it, or a hand-made directory) keeps
the command line's configuration as given, and the log says so in one line.

Examples:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> from sdqn_torchrl.config import TrainConfig
    >>> run = Path(tempfile.mkdtemp())
    >>> _ = (run / "config.json").write_text(json.dumps(
    ...     {"encoder": {"pod_map": True}, "env": {"num_actions": 4, "num_agvs": 2}}))
    >>> cfg = TrainConfig()
    >>> cfg.env.num_agvs = 8  # what the command line's env.num_agvs=8 composed
    >>> changed = compose_run_config(cfg, run, overrides=["env.num_agvs=8"])
    >>> cfg.encoder.pod_map, cfg.env.num_actions, cfg.env.num_agvs
    (True, 4, 8)
    >>> sorted(changed)
    ['encoder.pod_map', 'env.num_actions']
    >>> compose_run_config(TrainConfig(), run, overrides=["env.num_actions=5"])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: env.num_actions=5 conflicts with the run in ...
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Mapping, Sequence
from enum import Enum
from pathlib import Path
from typing import Any

__all__ = [
    "RUN_CONFIG_FILE",
    "RUN_SECTIONS",
    "RUN_KEYS",
    "NETWORK_KEYS",
    "INVOCATION_KEYS",
    "read_run_config",
    "command_line_keys",
    "compose_run_config",
]

log = logging.getLogger(__name__)

#: the file every training run writes into its run directory (the resolved configuration)
RUN_CONFIG_FILE = "config.json"
#: sections of ``config.json`` whose values are the base of every stage that reads the run
RUN_SECTIONS: tuple[str, ...] = ("env", "collision", "stall", "shaping", "encoder", "model", "eval")
#: single keys outside those sections: the env the network was trained in (its shield and the
#: reward terms that come with it), carried when the stage's ``algo`` schema has them
RUN_KEYS: tuple[str, ...] = (
    "algo.shield",
    "algo.shield_action",
    "algo.step_cost",
    "algo.override_penalty",
)
#: keys (or whole sections) the network was built from, with what a different value breaks
NETWORK_KEYS: dict[str, str] = {
    "encoder": "its input planes (the Q-network's in_channels) come from the encoder",
    "env.num_actions": "it has one output per action",
    "model.name": "that is its architecture",
    "model.bias": "that is its architecture",
    "model.init": "that is its architecture",
}
#: keys under :data:`RUN_SECTIONS` that belong to the command, never taken from the run
INVOCATION_KEYS: tuple[str, ...] = (
    "eval.shields",
    "eval.output_suffix",
    "eval.threads",
    "eval.seed",
    "model.grid_transfer",
)


def read_run_config(run_dir: str | Path) -> dict | None:
    """The configuration a run recorded (``<run_dir>/config.json``), or ``None`` without one.

    Examples:
        >>> import tempfile
        >>> read_run_config(tempfile.mkdtemp()) is None
        True
    """
    path = Path(run_dir) / RUN_CONFIG_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(
            f"{str(path)!r} is not a readable run configuration ({err}): restore it from the "
            f"run's checkpoint (sdqn-train resume=<run dir> rewrites it) or delete it to run on "
            "the command line's configuration alone"
        ) from err
    if not isinstance(data, dict):
        raise ValueError(f"{str(path)!r} holds no configuration (a JSON object was expected)")
    return data


def command_line_keys(overrides: Iterable[str]) -> set[str]:
    """The config keys a list of Hydra overrides sets (``hydra.*`` left out).

    ``a.b=v`` sets ``a.b``; a dict value (``encoder={pod_map:true}``) sets its keys; a group
    choice (``env=large``) or any other value of a bare top-level name sets the whole section.

    Examples:
        >>> sorted(command_line_keys(["env.num_agvs=4", "model=dueling_qnet",
        ...                           "encoder={pod_map:true}", "hydra.run.dir=x"]))
        ['encoder.pod_map', 'env.num_agvs', 'model']
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys: set[str] = set()
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        key = override.key_or_group
        if key == "hydra" or key.startswith("hydra."):
            continue
        value = None if override.is_delete() or override.is_sweep_override() else override.value()
        if isinstance(value, Mapping):
            keys.update(f"{key}.{k}" for k in _flatten(value))
        else:
            keys.add(key)
    return keys


def compose_run_config(
    cfg: Any,
    run_dir: str | Path,
    overrides: Sequence[str] | None = None,
) -> dict[str, Any] | None:
    """Make the run's recorded values the base of ``cfg`` (in place); the command line wins.

    Args:
        cfg: the stage's configuration (Hydra's ``DictConfig`` or a
            :class:`~sdqn_torchrl.config.TrainConfig`), changed in place.
        run_dir: the run directory the stage reads (``source=``).
        overrides: the command line's Hydra overrides; ``None``: those of the running Hydra
            app (none outside one).

    Returns:
        ``{key: the run's value}`` of every key the run's config changed in ``cfg``, or
        ``None`` when ``run_dir`` has no ``config.json`` (``cfg`` is left as it is).

    Raises:
        ValueError: a command-line value of a :data:`NETWORK_KEYS` key differs from the run's
            (the message names the key, the run's value and the fix), or ``config.json``
            records a value the current schema refuses.
    """
    run_dir = Path(run_dir)
    recorded = read_run_config(run_dir)
    if recorded is None:
        log.info(
            "source=%s has no %s (a run written before runs recorded their config, or a "
            "hand-made directory): the stage uses the command line's configuration as given",
            run_dir,
            RUN_CONFIG_FILE,
        )
        return None
    if overrides is None:
        overrides = _hydra_overrides()
    given = command_line_keys(overrides)
    changed: dict[str, Any] = {}
    conflicts: list[tuple[str, Any, Any]] = []
    for key, value in _run_values(recorded):
        parent, leaf = _parent(cfg, key)
        if parent is None or not _has(parent, leaf):
            continue  # a key this version no longer has (or the stage's algo schema lacks)
        current = _plain(getattr(parent, leaf))
        if _given(key, given):
            if _network_key(key) and current != value:
                conflicts.append((key, current, value))
            continue
        if current != value:
            try:
                setattr(parent, leaf, value)
            except Exception as err:  # omegaconf's ValidationError, a dataclass's own checks
                raise ValueError(
                    f"{str(run_dir / RUN_CONFIG_FILE)!r} records {key}={_arg(value)}, which this "
                    f"version's schema refuses ({err}); pass {key}=<value> on the command line"
                ) from err
            changed[key] = value
    if conflicts:
        detail = "; ".join(
            f"{key}={_arg(mine)} conflicts with the run in {str(run_dir)!r}: its network was "
            f"trained with {key}={_arg(theirs)} ({RUN_CONFIG_FILE}) and "
            f"{NETWORK_KEYS[_network_key(key)]}"
            for key, mine, theirs in conflicts
        )
        names = ", ".join(key for key, _, _ in conflicts)
        raise ValueError(
            f"{detail}. Drop the override ({names}): the run's value is used without it; or "
            "point source= at a run trained with the value you gave"
        )
    if changed:
        log.info(
            "source=%s: %s sets %s (command-line overrides win)",
            run_dir,
            RUN_CONFIG_FILE,
            ", ".join(f"{k}={_arg(v)}" for k, v in changed.items()),
        )
    else:
        log.info(
            "source=%s: the configuration already agrees with its %s", run_dir, RUN_CONFIG_FILE
        )
    return changed


def _run_values(recorded: Mapping) -> list[tuple[str, Any]]:
    """``(dotted key, value)`` of every recorded key a stage takes from the run."""
    values = []
    for section in RUN_SECTIONS:
        node = recorded.get(section)
        if isinstance(node, Mapping):
            values += [(f"{section}.{k}", v) for k, v in _flatten(node).items()]
    for key in RUN_KEYS:
        section, leaf = key.split(".", 1)
        node = recorded.get(section)
        if isinstance(node, Mapping) and leaf in node:
            values.append((key, node[leaf]))
    return [(k, v) for k, v in values if not any(_under(k, skip) for skip in INVOCATION_KEYS)]


def _flatten(node: Mapping, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in node.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def _under(key: str, prefix: str) -> bool:
    return key == prefix or key.startswith(f"{prefix}.")


def _given(key: str, given: set[str]) -> bool:
    # a section given whole (env=large) gives its keys; a key given gives its sub-keys
    return any(_under(key, g) for g in given)


def _network_key(key: str) -> str | None:
    return next((n for n in NETWORK_KEYS if _under(key, n)), None)


def _parent(cfg: Any, key: str) -> tuple[Any, str]:
    *path, leaf = key.split(".")
    node = cfg
    for part in path:
        if not _has(node, part):
            return None, leaf
        node = getattr(node, part)
    return node, leaf


def _has(node: Any, name: str) -> bool:
    if isinstance(node, Mapping):
        return name in node
    try:
        from omegaconf import DictConfig

        if isinstance(node, DictConfig):
            return name in node
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        pass
    return hasattr(node, name)


def _plain(value: Any) -> Any:
    """``value`` as JSON would hold it (containers, enums), to compare with ``config.json``."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            value = OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        pass
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple):
        return list(value)
    return value


def _arg(value: Any) -> str:
    """``value`` as it is written on the command line."""
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_arg(v) for v in value) + "]"
    return str(_plain(value))


def _hydra_overrides() -> list[str]:
    try:
        from hydra.core.hydra_config import HydraConfig

        return list(HydraConfig.get().overrides.task)
    except (ImportError, ValueError):  # not inside a Hydra app: nothing was given
        return []
