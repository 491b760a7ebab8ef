"""Planner-guided training: the teachers, the expert labeller and per-AGV samples.

A planner is a function of the state, so every state the learner visits can be labelled for free
(DAgger, Ross et al. 2011). What it labels is a *set*: a fleet planner breaks ties at random (two
PIBT runs agree on 88.6% of the actions at 8 AGVs, 99% up to moves of equal distance-to-go), so
the losses accept any move of the set of equally good ones instead of the planner's own pick.

* :class:`ExpertLabeller` writes ``("agents", "expert_action")`` and ``("agents", "expert_moves")``
  (bool ``[*B, A, 5]``) with the teacher of :data:`TEACHERS` (``shortest_path``, ``pibt``,
  ``token_passing`` or ``token_passing_zones``).
* :func:`agents_to_samples`: one replay sample per AGV-transition (flat keys of ``DQNLoss``).
* :func:`add_shield`: an env executed through a :class:`~sdqn_torchrl.transforms.SafetyFilter`.

The set-valued losses (:class:`~sdqn_torchrl.training.imitation.SetImitationLoss`,
:class:`~sdqn_torchrl.training.imitation.SetMarginLoss`) live in
:mod:`~sdqn_torchrl.training.imitation` and the behaviour-cloning stage
(:func:`~sdqn_torchrl.training.dagger.dagger_pretrain`) in :mod:`~sdqn_torchrl.training.dagger`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from sdqn_torchrl._moves import action_deltas
from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.envs.layout import WarehouseLayout
from sdqn_torchrl.modules import ShortestPathPolicy

__all__ = [
    "TEACHERS",
    "make_teacher",
    "ExpertLabeller",
    "agents_to_samples",
    "add_shield",
    "shield_kwargs",
]

ACTION = ("agents", "action")
ACTION_VALUE = ("agents", "action_value")
EXPERT_ACTION = ("agents", "expert_action")
EXPERT_MOVES = ("agents", "expert_moves")
_FAR = 1 << 30


def _shortest_path(layout, seed: int, device, **kwargs) -> TensorDictModuleBase:
    return ShortestPathPolicy(layout, detour_prob=0.0, seed=seed, device=device, **kwargs)


def _pibt(layout, seed: int, device, **kwargs) -> TensorDictModuleBase:
    try:
        from sdqn_torchrl.modules.pibt import PIBTPolicy
    except ImportError as err:  # pragma: no cover - until the fleet planner is merged
        raise ImportError(
            "algo.teacher='pibt' needs sdqn_torchrl.modules.pibt.PIBTPolicy (the fleet planner); "
            "use algo.teacher=shortest_path on a tree without it"
        ) from err
    return PIBTPolicy(layout, seed=seed, device=device, **kwargs)


def _token_passing(zone_rule: bool) -> Callable[..., TensorDictModuleBase]:
    def factory(layout, seed: int, device, **kwargs) -> TensorDictModuleBase:
        from sdqn_torchrl.modules.planners import make_planner

        # deterministic: no seed; the name's preset (zone_rule) comes from the planner registry
        name = "token_passing_zones" if zone_rule else "token_passing"
        return make_planner(name, layout, device=device, **kwargs)

    return factory


#: teacher name -> factory ``(layout, seed, device, **kwargs) -> module writing ("agents",
#: "action")``. ``shortest_path`` labels the set of shortest moves (other AGVs ignored, as in the
#: single-AGV setting); the fleet teachers label their action plus the conflict-free moves of
#: equal distance-to-go. ``token_passing_zones`` plans with the PIBT shield's dead-end-zone rule,
#: so its own actions pass the strict shield (the teacher for a shielded student).
TEACHERS: dict[str, Callable[..., TensorDictModuleBase]] = {
    "shortest_path": _shortest_path,
    "pibt": _pibt,
    "token_passing": _token_passing(zone_rule=False),
    "token_passing_zones": _token_passing(zone_rule=True),
}


def make_teacher(
    name: str, layout, seed: int = 0, device: str | torch.device = "cpu", **kwargs
) -> TensorDictModuleBase:
    """The planner called ``name`` in :data:`TEACHERS` (a clear error for unknown names)."""
    if name not in TEACHERS:
        raise ValueError(
            f"algo.teacher must be one of {sorted(TEACHERS)}, got {name!r}; register a new one in "
            "sdqn_torchrl.training.guided.TEACHERS"
        )
    return TEACHERS[name](layout, seed, device, **kwargs)


class ExpertLabeller(TensorDictModuleBase):
    """Labels every agent's state with its teacher's action and the set of equally good moves.

    Writes ``("agents", "expert_action")`` (int64 ``[*B, A]``) and ``("agents", "expert_moves")``
    (bool ``[*B, A, 5]``, actions 0 up, 1 right, 2 down, 3 left, 4 stay) and leaves the executed
    ``("agents", "action")`` alone, so placed after the acting policy, every stored transition
    carries the teacher's choice in its own state (DAgger labels).

    The set:

    * ``shortest_path``: the moves that start a shortest path to the target, ignoring other
      AGVs ("stay" only when no move helps). Every such move brings the AGV closer, so a policy
      that always picks from the set cannot loop.
    * fleet teachers (``pibt``): the teacher's own action plus every other action whose next cell
      has the same distance-to-go and is conflict-free against the *other* agents' teacher moves
      (the env's action mask at ``t``, no other agent's next cell, for "stay" no agent entering
      the cell). PIBT breaks ties between such moves at random.

    Args:
        layout: the warehouse (name, path or :class:`~sdqn_torchrl.envs.WarehouseLayout`).
        teacher: a name of :data:`TEACHERS` or a module writing ``("agents", "action")``.
        seed: the teacher's seed.
        device: where the distance tables live.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv
        >>> env = RMFSEnv("paper", num_agvs=2, batch_size=[3], seed=0)
        >>> td = ExpertLabeller(env.layout)(env.reset())
        >>> td["agents", "expert_moves"].shape, td["agents", "expert_action"].shape
        (torch.Size([3, 2, 5]), torch.Size([3, 2]))
        >>> bool(td["agents", "expert_moves"].gather(-1, td["agents", "expert_action"].unsqueeze(-1)).all())
        True
    """

    def __init__(
        self,
        layout: str | WarehouseLayout = "paper",
        teacher: str | TensorDictModuleBase = "shortest_path",
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__()
        self.layout = WarehouseLayout.load(layout)
        self.teacher_name = teacher if isinstance(teacher, str) else type(teacher).__name__
        self.planner = (
            make_teacher(teacher, self.layout, seed=seed, device=device)
            if isinstance(teacher, str)
            else teacher
        )
        # shortest_shortest moves / distance lookups (ShortestPathPolicy owns the tables)
        self.paths = ShortestPathPolicy(self.layout, detour_prob=0.0, seed=seed, device=device)
        self.register_buffer("deltas", action_deltas(device))
        self.in_keys = list(self.paths.in_keys)
        self.out_keys = [EXPERT_ACTION, EXPERT_MOVES]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # the planner writes ("agents", "action") on a shallow copy: the executed action stays
        scratch = tensordict.copy()
        expert = self.planner(scratch).get(ACTION)
        tensordict.set(EXPERT_ACTION, expert)
        if self.teacher_name == "shortest_path":
            moves = self.paths.shortest_moves(tensordict)
            moves = torch.cat([moves, ~moves.any(-1, keepdim=True)], dim=-1)
        else:
            moves = self.equal_moves(tensordict, expert)
        tensordict.set(EXPERT_MOVES, moves)
        return tensordict

    def distance_to_go(self, tensordict: TensorDictBase, cells: torch.Tensor) -> torch.Tensor:
        """Distance from ``cells`` ``[*B, A, K, 2]`` to each agent's target (``2**30``: not
        enterable, off the grid or unreachable)."""
        height, width = self.layout.shape
        paths = self.paths
        target = tensordict.get(paths.target_key)
        loaded = tensordict.get(paths.loaded_key).reshape(target.shape[:-1]).long()
        inside = (
            (cells[..., 0] >= 0)
            & (cells[..., 0] < height)
            & (cells[..., 1] >= 0)
            & (cells[..., 1] < width)
        )
        idx = cells[..., 0].clamp(0, height - 1) * width + cells[..., 1].clamp(0, width - 1)
        target_idx = (target[..., 0] * width + target[..., 1]).unsqueeze(-1).expand_as(idx)
        load_idx = loaded.unsqueeze(-1).expand_as(idx)
        here = tensordict.get(paths.position_key)
        own = (here[..., 0] * width + here[..., 1]).unsqueeze(-1) == idx  # staying is allowed
        enterable = inside & (paths.passable[load_idx, idx] | (idx == target_idx) | own)
        return torch.where(enterable, paths.distance[load_idx, target_idx, idx], _FAR)

    def equal_moves(self, tensordict: TensorDictBase, expert: torch.Tensor) -> torch.Tensor:
        """bool ``[*B, A, 5]``: ``expert`` plus the conflict-free actions of equal distance-to-go."""
        height, width = self.layout.shape
        pos = tensordict.get(self.paths.position_key)  # [*B, A, 2]
        mask = tensordict.get(self.paths.mask_key)  # [*B, A, 5]
        cells = pos.unsqueeze(-2) + self.deltas  # [*B, A, 5, 2]
        dist = self.distance_to_go(tensordict, cells)
        expert_dist = dist.gather(-1, expert.unsqueeze(-1))
        flat = cells[..., 0].clamp(0, height - 1) * width + cells[..., 1].clamp(0, width - 1)
        nxt = flat.gather(-1, expert.unsqueeze(-1)).squeeze(-1)  # [*B, A] teacher's next cells
        # how many *other* agents end the teacher's step in each candidate cell
        taken = (flat.unsqueeze(-1) == nxt.unsqueeze(-2).unsqueeze(-2)).sum(-1)  # [*B, A, 5]
        own = flat == nxt.unsqueeze(-1)
        free = (taken - own.long()) == 0
        moves = mask & free & (dist == expert_dist) & (expert_dist < _FAR)
        return moves.scatter(-1, expert.unsqueeze(-1), True)


def agents_to_samples(
    batch: TensorDictBase,
    with_expert: bool = False,
    executed_key: NestedKey | None = None,
) -> TensorDict:
    """One sample per AGV-transition: flatten ``[*B, A]`` into the batch, drop idle agents.

    The output has flat keys ``observation``, ``action`` (and ``expert_action``,
    ``expert_moves``) and ``("next", "observation" | "reward" | "done" | "terminated")``, the
    defaults of :class:`~torchrl.objectives.DQNLoss`. Leg ends are terminal
    (``("agents", "terminated")``).

    ``executed_key``: shielded training. ``None`` keeps the policy's action (the proposal:
    what the collector records under ``("agents", "action")``); a key of the step's ``"next"``
    (a shield's ``executed_action_key``, e.g. ``("agents", "executed_action")``) stores the
    action the shield executed instead, so the TD target ``r + gamma * max Q(s')`` is
    attached to the action that produced ``s'``.
    """
    agents = batch.get("agents")
    nxt = batch.get("next").get("agents")
    keep = agents.get("phase").reshape(-1) != PHASE_IDLE  # idle agents carry no task signal
    action = agents.get("action")
    if executed_key is not None:
        action = batch.get("next").get(executed_key, None)
        if action is None:
            raise KeyError(
                f"agents_to_samples: no ('next', {executed_key!r}) in the batch: the training "
                "env needs a SafetyFilter with executed_action_key set (make_train_env does it)."
            )
    out = {
        "observation": agents.get("observation"),
        "action": action,
        ("next", "observation"): nxt.get("observation"),
        ("next", "reward"): nxt.get("reward"),
        ("next", "done"): nxt.get("done"),
        ("next", "terminated"): nxt.get("terminated"),
    }
    if with_expert:
        out["expert_action"] = agents.get("expert_action")
        out["expert_moves"] = agents.get("expert_moves")
    n = agents.batch_size.numel()
    flat = TensorDict(
        {k: v.reshape(n, *v.shape[agents.batch_dims :]) for k, v in out.items()}, batch_size=[n]
    )
    return flat[keep]


def add_shield(env, fallback: str, **kwargs):
    """Insert a :class:`~sdqn_torchrl.transforms.SafetyFilter` as the env's first transform.

    ``fallback``: ``"stay"``, ``"best_safe"`` or ``"pibt"`` (the policy's action values are the
    preference order of the PIBT shield); ``kwargs`` go to the filter (e.g.
    ``pibt_age_fallback=``). Returns ``env`` (modified in place).
    """
    from sdqn_torchrl.transforms import SafetyFilter

    env.insert_transform(0, SafetyFilter(fallback=fallback, **kwargs))
    return env


def shield_kwargs(cfg: Any, fallback: str) -> dict:
    """Extra :class:`SafetyFilter` arguments of ``cfg.eval`` for ``fallback="pibt"`` (the age
    fallback, if any, the mode, the stall fallback and the zone strictness)."""
    if fallback != "pibt":
        return {}
    from sdqn_torchrl.training.env_factory import pibt_options

    age = getattr(cfg.eval, "pibt_age_fallback", None)
    return {**({} if age is None else {"pibt_age_fallback": age}), **pibt_options(cfg)}
