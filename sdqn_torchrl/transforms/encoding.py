"""The paper's SNN-friendly state: binary per-agent planes rendered from grid coordinates."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Binary, Composite
from torchrl.envs.transforms import Transform

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["BinaryMapEncoder", "CHANNELS", "FLEET_CHANNELS"]

#: Channel names the encoder knows. One-hot planes: ``position``, ``last_position``, ``target``;
#: ``loaded``: the whole plane is 1 when the agent carries a pod; ``others``: cells of the other
#: agents; ``pod_map``: the env's ``[*B, H, W]`` map (same for every agent). Fleet planes (off in
#: the paper): ``others_loaded`` (cells of the other loaded agents), ``others_targets`` (targets of
#: the other busy agents), ``higher_priority`` (cells of the other busy agents that waited longer
#: since their last goal, the priority of PIBT-style planners).
CHANNELS = (
    "position",
    "last_position",
    "target",
    "loaded",
    "others",
    "pod_map",
    "others_loaded",
    "others_targets",
    "higher_priority",
)
#: the optional fleet planes, in the order the constructor switches append them
FLEET_CHANNELS = ("others_loaded", "others_targets", "higher_priority")
_ONE_HOT = ("position", "last_position", "target")
_PAIRWISE = FLEET_CHANNELS


class BinaryMapEncoder(Transform):
    """Renders every agent's observation as binary planes ``[*B, A, C, H, W]`` (paper, Fig. 1b).

    The planes are the SNN's input spikes as they are: no rate or latency coding is needed. For
    each agent (the group dims ``[*B, A]`` are taken from the coordinate entries):

    * ``"position"``, ``"last_position"``, ``"target"``: one 1 at the agent's ``(row, col)``;
    * ``"loaded"``: the whole plane is 1 while the agent carries a pod, else 0;
    * ``"others"``: a 1 at every cell occupied by another agent of the same environment;
    * ``"pod_map"`` (off by default, as in the paper): the env's ``[*B, H, W]`` boolean map,
      identical for all agents (lets a policy generalise across layouts).
    * fleet planes (off by default, as in the paper), what a fleet planner's joint action depends
      on and the five planes do not show: ``"others_loaded"`` (a 1 at every other loaded agent),
      ``"others_targets"`` (a 1 at the target of every other busy agent, i.e. phase not idle) and
      ``"higher_priority"`` (a 1 at every other busy agent whose ``age_key``, the steps since its
      last goal written by :class:`~sdqn_torchrl.transforms.StepsSinceGoal`, is larger than the
      agent's own: PIBT's priority order). They are rendered from ``[*B, A, A]`` pairwise masks
      and one scatter-add each, no loop over agents.

    The channels are emitted in the order given. Rendering is one scatter for the one-hot planes
    plus broadcasts for the full planes: no Python loop over environments or agents. The output
    spec is :class:`~torchrl.data.Binary` with the chosen ``dtype`` (torchrl's ``Binary`` accepts
    float dtypes, and a float output feeds the Q-network without a cast). Coordinates must lie
    inside the grid.

    The transform runs on reset and on every step, and also on stored data (``forward``): a
    replay buffer can keep the compact coordinates and render the planes at sampling time (a
    second encoder with ``("next", ...)`` keys renders the next observation).

    Cost: the planes are large (``N * A * C * H * W`` values, 10 MB in bool and 42 MB in float32
    at N=1024, A=8, C=5, 16x16), so the step is memory-bound: allocating and filling them
    dominates. ``dtype=torch.bool`` is the cheapest to render and 4x smaller in a replay buffer.
    Every partial reset pays more: the reset output is rendered for the whole batch, then
    torchrl 0.15 merges it into the running data with a full-size ``torch.where`` over every
    entry (``torchrl.envs.utils._update_during_reset``), about 3 ns per value on one core
    here, which makes a step with a partial reset several times slower than one without.

    Args:
        grid_shape: ``(H, W)`` of the grid.
        channels: channel names, a subset of :data:`CHANNELS`, in output order.
        pod_map: append the ``"pod_map"`` channel (if not already listed).
        others_loaded, others_targets, higher_priority: append that fleet channel (if not already
            listed), after ``pod_map``.
        dtype: output dtype, ``torch.bool`` or a float/int dtype (values 0 and 1).
        out_key: where the planes are written.
        position_key, last_position_key, target_key: int64 ``[*B, A, 2]`` ``(row, col)`` entries.
        loaded_key: bool ``[*B, A, 1]`` (or ``[*B, A]``) entry.
        pod_map_key: bool ``[*B, H, W]`` entry, read only when the ``pod_map`` channel is on.
        phase_key: int64 ``[*B, A, 1]`` task phase (3 = idle), read by ``others_targets`` and
            ``higher_priority``.
        age_key: int64 ``[*B, A, 1]`` steps since the agent's last goal, read by
            ``higher_priority``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = TransformedEnv(
        ...     RMFSEnv(layout="paper", num_agvs=2, batch_size=[4], seed=0),
        ...     BinaryMapEncoder(grid_shape=(16, 16)),
        ... )
        >>> obs = env.reset()["agents", "observation"]
        >>> obs.shape, obs.dtype
        (torch.Size([4, 2, 5, 16, 16]), torch.float32)
        >>> obs[:, :, 0].sum((-1, -2))  # one 1 per agent in the position plane
        tensor([[1., 1.],
                [1., 1.],
                [1., 1.],
                [1., 1.]])
    """

    invertible = False

    def __init__(
        self,
        grid_shape: Sequence[int],
        channels: Sequence[str] = ("position", "last_position", "target", "loaded", "others"),
        pod_map: bool = False,
        others_loaded: bool = False,
        others_targets: bool = False,
        higher_priority: bool = False,
        dtype: torch.dtype = torch.float32,
        out_key: NestedKey = ("agents", "observation"),
        position_key: NestedKey = ("agents", "position"),
        last_position_key: NestedKey = ("agents", "last_position"),
        target_key: NestedKey = ("agents", "target"),
        loaded_key: NestedKey = ("agents", "loaded"),
        pod_map_key: NestedKey = "pod_map",
        phase_key: NestedKey = ("agents", "phase"),
        age_key: NestedKey = ("agents", "goal_age"),
    ) -> None:
        if len(grid_shape) != 2 or min(grid_shape) < 1:
            raise ValueError(f"BinaryMapEncoder: grid_shape must be (H, W), got {grid_shape!r}.")
        channels = tuple(channels)
        switches = {
            "pod_map": pod_map,
            "others_loaded": others_loaded,
            "others_targets": others_targets,
            "higher_priority": higher_priority,
        }
        for name, on in switches.items():
            if on and name not in channels:
                channels = (*channels, name)
        unknown = [c for c in channels if c not in CHANNELS]
        if unknown or not channels or len(set(channels)) != len(channels):
            raise ValueError(
                f"BinaryMapEncoder: channels must be distinct names from {CHANNELS}, got "
                f"{channels!r}."
            )
        self.grid_shape = (int(grid_shape[0]), int(grid_shape[1]))
        self.channels = channels
        self.dtype = dtype
        self.out_key = unravel_key(out_key)
        self.position_key = unravel_key(position_key)
        self.key_of = {
            "position": self.position_key,
            "last_position": unravel_key(last_position_key),
            "target": unravel_key(target_key),
            "loaded": unravel_key(loaded_key),
            "pod_map": unravel_key(pod_map_key),
        }
        self.phase_key = unravel_key(phase_key)
        self.age_key = unravel_key(age_key)
        needs = {
            "others": (),
            "others_loaded": (self.key_of["loaded"],),
            "others_targets": (self.key_of["target"], self.phase_key),
            "higher_priority": (self.phase_key, self.age_key),
        }
        # "others" and the fleet planes are rendered from the positions (and what `needs` says)
        in_keys = []
        for name in channels:
            for key in needs.get(name, (self.key_of.get(name),)):
                if key not in in_keys:
                    in_keys.append(key)
        if self.position_key not in in_keys:
            in_keys.insert(0, self.position_key)
        super().__init__(in_keys=in_keys, out_keys=[self.out_key])

    @property
    def num_channels(self) -> int:
        """Number of output planes ``C``."""
        return len(self.channels)

    def _flat_index(self, coords: torch.Tensor) -> torch.Tensor:
        """``[..., 2]`` (row, col) -> ``[...]`` index ``row * W + col``."""
        return coords[..., 0] * self.grid_shape[1] + coords[..., 1]

    def render(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The planes ``[*B, A, C, H, W]`` for the coordinates in ``tensordict``."""
        height, width = self.grid_shape
        cells = height * width
        position = tensordict.get(self.position_key)
        lead = position.shape[:-1]  # [*B, A]
        # Rendered as bool whatever the output dtype: the planes are memory-bound and one byte
        # per value is the cheapest to fill; a float output is one conversion at the end
        # (faster than filling 4-byte planes). One zero fill, broadcasts for the full planes,
        # one scatter for every one-hot entry.
        out = torch.zeros(
            (*lead, self.num_channels, cells), dtype=torch.bool, device=position.device
        )
        own = self._flat_index(position)  # [*B, A]
        index, src = [], []
        for c, name in enumerate(self.channels):
            if name in _ONE_HOT:
                key = self.key_of[name]
                coords = position if key == self.position_key else tensordict.get(key)
                index.append(c * cells + self._flat_index(coords))
                src.append(None)
            elif name == "loaded":
                loaded = tensordict.get(self.key_of["loaded"]).reshape(*lead, 1)
                out[..., c, :] = loaded
            elif name == "pod_map":
                pods = tensordict.get(self.key_of["pod_map"])
                out[..., c, :] = pods.reshape(*lead[:-1], 1, cells)
            elif name in _PAIRWISE:
                cell, include = self._pairwise(name, tensordict, position, own)
                # include[..., i, j]: agent i's plane shows agent j at cell[..., j]
                count = torch.zeros((*lead, cells), dtype=torch.uint8, device=position.device)
                count.scatter_add_(
                    -1, cell.unsqueeze(-2).expand_as(include), include.to(torch.uint8)
                )
                out[..., c, :] = count.bool()
            else:  # "others": occupancy of the env, minus the agent itself
                # a byte per cell is enough to count fewer than 256 agents
                count = torch.uint8 if lead[-1] < 256 else torch.int32
                occupancy = torch.zeros((*lead[:-1], cells), dtype=count, device=position.device)
                occupancy.scatter_add_(-1, own, torch.ones_like(own, dtype=count))
                # .bool() (nonzero) is a vectorised cast; `> 0` on uint8 is ~15x slower here
                out[..., c, :] = occupancy.bool().unsqueeze(-2)
                # own cell: 1 only if another agent shares it
                index.append(c * cells + own)
                src.append(occupancy.gather(-1, own) > 1)
        if index:
            index_t = torch.stack(index, -1)
            values = torch.stack(
                [torch.ones_like(own, dtype=torch.bool) if s is None else s for s in src], -1
            )
            out.view(*lead, self.num_channels * cells).scatter_(-1, index_t, values)
        out = out.view(*lead, self.num_channels, height, width)
        if self.dtype is not torch.bool:
            # through uint8: the bool -> float kernel is slower than the uint8 -> float one
            out = out.view(torch.uint8).to(self.dtype)
        return out

    def _pairwise(
        self, name: str, tensordict: TensorDictBase, position: torch.Tensor, own: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(cell index ``[*B, A]`` of each agent j, mask ``[*B, A, A]`` of the j agent i sees)."""
        agents = own.shape[-1]
        other = ~torch.eye(agents, dtype=torch.bool, device=own.device)
        if name == "others_loaded":
            loaded = tensordict.get(self.key_of["loaded"]).reshape(own.shape)
            return own, other & loaded.unsqueeze(-2)
        busy = tensordict.get(self.phase_key).reshape(own.shape) != PHASE_IDLE
        if name == "others_targets":
            target = self._flat_index(tensordict.get(self.key_of["target"]))
            return target, other & busy.unsqueeze(-2)
        age = tensordict.get(self.age_key, None)
        if age is None:
            raise KeyError(
                f"BinaryMapEncoder: the 'higher_priority' plane needs {self.age_key!r} (steps "
                "since each agent's last goal): put a StepsSinceGoal transform before the "
                "encoder, or set age_key= to the env's entry."
            )
        age = age.reshape(own.shape)
        higher = age.unsqueeze(-2) > age.unsqueeze(-1)  # [..., i, j]: j waited longer than i
        return own, other & busy.unsqueeze(-2) & higher

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_key, self.render(next_tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        try:
            position_spec = observation_spec[self.position_key]
        except KeyError as err:
            raise KeyError(
                f"BinaryMapEncoder: the env has no {self.position_key!r} observation; set "
                "position_key= (and the other *_key arguments) to the env's coordinate entries."
            ) from err
        lead = position_spec.shape[:-1]
        observation_spec[self.out_key] = Binary(
            n=self.grid_shape[1],
            shape=(*lead, self.num_channels, *self.grid_shape),
            dtype=self.dtype,
            device=observation_spec.device,
        )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(grid_shape={self.grid_shape}, channels={self.channels}, "
            f"dtype={self.dtype}, out_key={self.out_key})"
        )
