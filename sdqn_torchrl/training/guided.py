"""Planner-guided training: the expert labeller, set-valued imitation losses, DAgger rounds.

A planner is a function of the state, so every state the learner visits can be labelled for free
(DAgger, Ross et al. 2011). What it labels is a *set*: a fleet planner breaks ties at random (two
PIBT runs agree on 88.6% of the actions at 8 AGVs, 99% up to moves of equal distance-to-go), so
the losses accept any move of the set of equally good ones instead of the planner's own pick.

* :class:`ExpertLabeller` writes ``("agents", "expert_action")`` and ``("agents", "expert_moves")``
  (bool ``[*B, A, 5]``) with the teacher of :data:`TEACHERS` (``shortest_path`` or ``pibt``).
* :class:`SetImitationLoss`: ``-log sum_{a in S} softmax(Q)(a)`` (behaviour cloning towards S).
* :class:`SetMarginLoss`: DQfD's large-margin loss ``max_a [Q(a) + l(a)] - max_{a in S} Q(a)``.
* :func:`dagger_pretrain`: the behaviour-cloning stage of ``algo=ddqn_guided`` (teacher
  demonstrations, then the learner's own states, optionally executed through a shield).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from sdqn_torchrl._moves import STAY, action_deltas
from sdqn_torchrl.envs import PHASE_IDLE
from sdqn_torchrl.envs.layout import WarehouseLayout
from sdqn_torchrl.modules import ShortestPathPolicy

__all__ = [
    "TEACHERS",
    "make_teacher",
    "ExpertLabeller",
    "SetImitationLoss",
    "SetMarginLoss",
    "margin_loss",
    "behaviour_cloning_step",
    "agents_to_samples",
    "add_shield",
    "dagger_pretrain",
    "fleet_mix_envs",
    "fleet_streams",
    "make_bc_state",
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


#: teacher name -> factory ``(layout, seed, device, **kwargs) -> module writing ("agents",
#: "action")``. ``shortest_path`` labels the set of shortest moves (other AGVs ignored, as in the
#: single-AGV setting); the fleet teachers label their action plus the conflict-free moves of
#: equal distance-to-go.
TEACHERS: dict[str, Callable[..., TensorDictModuleBase]] = {
    "shortest_path": _shortest_path,
    "pibt": _pibt,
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


def agents_to_samples(batch: TensorDictBase, with_expert: bool = False) -> TensorDict:
    """One sample per AGV-transition: flatten ``[*B, A]`` into the batch, drop idle agents.

    The output has flat keys ``observation``, ``action`` (and ``expert_action``,
    ``expert_moves``) and ``("next", "observation" | "reward" | "done" | "terminated")``, the
    defaults of :class:`~torchrl.objectives.DQNLoss`. Leg ends are terminal
    (``("agents", "terminated")``).
    """
    agents = batch.get("agents")
    nxt = batch.get("next").get("agents")
    keep = agents.get("phase").reshape(-1) != PHASE_IDLE  # idle agents carry no task signal
    out = {
        "observation": agents.get("observation"),
        "action": agents.get("action"),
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


def _target_set(
    num_actions: int, expert_action: torch.Tensor | None, expert_moves: torch.Tensor | None
) -> torch.Tensor:
    """bool ``[N, num_actions]`` accepted set (the expert's action when no set is given)."""
    if expert_moves is not None:
        return expert_moves[..., :num_actions]
    return torch.zeros(
        (*expert_action.shape, num_actions), dtype=torch.bool, device=expert_action.device
    ).scatter(
        -1,
        expert_action.clamp(max=num_actions - 1).unsqueeze(-1),
        expert_action.unsqueeze(-1) < num_actions,
    )


class SetImitationLoss(LossModule):
    """Behaviour cloning towards a set: ``-log sum_{a in S} softmax(Q(s))(a)`` (Q-values as logits).

    Any move of the accepted set ``S`` (``expert_moves``) is right, so the network need not learn
    the planner's arbitrary tie-breaking. States with an empty set (a 4-action network when only
    "stay" helps) are dropped. Also reports ``accuracy`` (argmax in S), ``exact`` (argmax = the
    teacher's own action) and ``stay_rate`` (argmax = stay, a 5-action network only), the
    failure mode of imitated fleet policies that freeze the warehouse.

    Args:
        network: maps ``observation`` ``[N, C, H, W]`` to Q-values ``[N, K]``.
        stay_action: the index of "stay".

    Examples:
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> loss = SetImitationLoss(PaperQNet(5, 5, (16, 16)))
        >>> batch = TensorDict(
        ...     {
        ...         "observation": torch.rand(8, 5, 16, 16),
        ...         "expert_action": torch.zeros(8, dtype=torch.long),
        ...         "expert_moves": torch.eye(5, dtype=torch.bool)[[0, 0, 1, 1, 2, 2, 3, 4]],
        ...     },
        ...     [8],
        ... )
        >>> sorted(loss(batch).keys())
        ['accuracy', 'exact', 'loss_imitation', 'stay_rate']
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the loss: ``observation``, ``expert_action``, ``expert_moves``."""

        observation: NestedKey = "observation"
        expert_action: NestedKey = "expert_action"
        expert_moves: NestedKey = "expert_moves"

    default_keys = _AcceptedKeys

    def __init__(self, network: nn.Module, stay_action: int = STAY) -> None:
        super().__init__()
        self.network = network
        self.stay_action = int(stay_action)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        logits = self.network(tensordict.get(keys.observation).float())
        moves = _target_set(
            logits.shape[-1],
            tensordict.get(keys.expert_action, None),
            tensordict.get(keys.expert_moves, None),
        )
        valid = moves.any(-1)
        logits, moves = logits[valid], moves[valid]
        loss = (logits.logsumexp(-1) - torch.where(moves, logits, -torch.inf).logsumexp(-1)).mean()
        greedy = logits.detach().argmax(-1)
        out = {
            "loss_imitation": loss,
            "accuracy": moves.gather(-1, greedy.unsqueeze(-1)).float().mean(),
            "stay_rate": (greedy == self.stay_action).float().mean(),
        }
        expert = tensordict.get(keys.expert_action, None)
        out["exact"] = (
            (greedy == expert[valid]).float().mean()
            if expert is not None
            else torch.tensor(math.nan)
        )
        return TensorDict(out, [])


class SetMarginLoss(LossModule):
    """DQfD's large-margin loss towards a set: ``max_a [Q(s, a) + l(a)] - max_{a in S} Q(s, a)``.

    ``l`` is 0 on the accepted set ``S`` and ``margin`` elsewhere (Hester et al. 2018), so after
    DDQN fine-tuning some move of ``S`` stays at least ``margin`` above every other action. It
    reads the Q-values from ``action_value`` when present (no second forward pass), else runs
    ``network`` on ``observation``.

    Args:
        network: maps ``observation`` to Q-values (used when ``action_value`` is absent).
        margin: the margin ``l`` off the set.

    Examples:
        >>> batch = TensorDict(
        ...     {"action_value": torch.tensor([[1.0, 0.0, 0.5]]), "expert_moves": torch.tensor([[False, True, True]])},
        ...     [1],
        ... )
        >>> SetMarginLoss(None, margin=0.8)(batch)["loss_margin"]  # max(1.8, 0, 0.5) - 0.5
        tensor(1.3000)
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of the loss: ``observation``, ``action_value``, ``expert_action``,
        ``expert_moves``."""

        observation: NestedKey = "observation"
        action_value: NestedKey = "action_value"
        expert_action: NestedKey = "expert_action"
        expert_moves: NestedKey = "expert_moves"

    default_keys = _AcceptedKeys

    def __init__(self, network: nn.Module | None, margin: float = 0.8) -> None:
        super().__init__()
        self.network = network
        self.margin = float(margin)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        q = tensordict.get(keys.action_value, None)
        if q is None:
            if self.network is None:
                raise KeyError(
                    f"SetMarginLoss: no {keys.action_value!r} in the batch and no network to "
                    "compute it"
                )
            q = self.network(tensordict.get(keys.observation).float())
        value = margin_loss(
            q,
            tensordict.get(keys.expert_action, None),
            self.margin,
            tensordict.get(keys.expert_moves, None),
        )
        return TensorDict({"loss_margin": value}, [])


def margin_loss(
    q: torch.Tensor,
    expert_action: torch.Tensor | None,
    margin: float,
    expert_moves: torch.Tensor | None = None,
) -> torch.Tensor:
    """DQfD large-margin loss ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` (mean).

    With ``expert_moves`` (bool ``[..., >= A]``), every move of the set counts as the expert's:
    ``l`` is 0 on the set and ``Q(s, a_E)`` is the best value on the set. States with an empty
    set are ignored (0 if none is left).
    """
    moves = _target_set(q.shape[-1], expert_action, expert_moves)
    valid = moves.any(-1)
    q, moves = q[valid], moves[valid]
    if q.numel() == 0:
        return q.sum()
    penalty = torch.where(moves, 0.0, margin)
    q_expert = torch.where(moves, q, -torch.inf).amax(-1)
    return ((q + penalty).amax(-1) - q_expert).mean()


def behaviour_cloning_step(
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch: TensorDictBase,
    max_grad_norm: float,
    loss_module: SetImitationLoss | None = None,
) -> tuple[float, float]:
    """One :class:`SetImitationLoss` step on ``batch``; returns loss, accuracy (argmax in S).

    Without ``expert_moves`` in the batch the set is the single ``expert_action``
    (cross-entropy).
    """
    loss_module = loss_module if loss_module is not None else SetImitationLoss(net)
    out = loss_module(batch)
    optimizer.zero_grad(set_to_none=True)
    out["loss_imitation"].backward()
    nn.utils.clip_grad_norm_(net.parameters(), max_grad_norm)
    optimizer.step()
    return float(out["loss_imitation"].detach()), float(out["accuracy"])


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
    """Extra :class:`SafetyFilter` arguments of ``cfg.eval`` (the PIBT age fallback, if any)."""
    age = getattr(cfg.eval, "pibt_age_fallback", None)
    return {} if age is None or fallback != "pibt" else {"pibt_age_fallback": age}


def _preference_from_action(td: TensorDictBase, num_actions: int) -> None:
    """A teacher has no Q-values: give a shield its action as the first preference."""
    action = td.get(ACTION)
    td.set(
        ACTION_VALUE,
        torch.nn.functional.one_hot(action.clamp(max=num_actions - 1), num_actions).float(),
    )


@torch.no_grad()
def heldout_agreement(net: nn.Module, samples: TensorDictBase, chunk: int = 2048) -> dict:
    """Agreement of ``net``'s greedy action with the labels of ``samples`` it was not trained on:
    ``exact`` (= the teacher's action), ``set`` (in the accepted set), ``stay_rate``."""
    loss = SetImitationLoss(net)
    rows = [loss(samples[i : i + chunk]) for i in range(0, len(samples), chunk)]
    if not rows:
        return {"exact": math.nan, "set": math.nan, "stay_rate": math.nan}
    w = torch.tensor([min(chunk, len(samples) - i) for i in range(0, len(samples), chunk)])
    w = w.float() / w.sum()

    def mean(key):
        return float(sum(float(r[key]) * wi for r, wi in zip(rows, w)))

    return {"exact": mean("exact"), "set": mean("accuracy"), "stay_rate": mean("stay_rate")}


def make_bc_state(algo: Any, net: nn.Module, device: torch.device | str) -> dict:
    """The behaviour-cloning state a run checkpoints: ``demo`` buffer and ``optimizer``.

    Built before the run's checkpoint so that a resume during behaviour cloning restores them
    (the DAgger round counter lives in ``run_state``).
    """
    demo = TensorDictReplayBuffer(
        storage=LazyTensorStorage(max(algo.buffer_size, 1), device=device),
        batch_size=algo.bc_batch_size,
    )
    return {"demo": demo, "optimizer": torch.optim.Adam(net.parameters(), lr=algo.bc_lr)}


@dataclass
class _FleetStream:
    """One fleet size's DAgger rollout: its env, teacher labeller, demonstrator, last state."""

    num_agvs: int
    env: Any
    labeller: ExpertLabeller
    demonstrator: TensorDictModuleBase
    td: TensorDictBase | None = None


def fleet_mix_envs(num_envs: int, num_agvs: int, mix: list[int] | tuple[int, ...]) -> list[int]:
    """Warehouses per fleet size of ``algo.fleet_mix``: each size gets an equal share of the
    run's ``num_envs * num_agvs`` agent-states per step (at least one warehouse).

    Examples:
        >>> fleet_mix_envs(16, 8, [1, 2, 4, 8])
        [32, 16, 8, 4]
    """
    if not mix:
        return [int(num_envs)]
    bad = [n for n in mix if isinstance(n, bool) or int(n) != n or n < 1]
    if bad or len(set(mix)) != len(mix):
        raise ValueError(
            f"algo.fleet_mix must list distinct fleet sizes >= 1 (e.g. [1, 2, 4, 8]), got {list(mix)}"
        )
    share = num_envs * num_agvs / len(mix)
    return [max(1, round(share / int(n))) for n in mix]


def fleet_streams(cfg: Any, env, shield: str) -> list[_FleetStream]:
    """The DAgger rollouts of ``cfg``: one per fleet size of ``algo.fleet_mix`` (``[]``: the
    run's own ``env.num_agvs``). A size of the mix gets its own env on its own ``train``-stream
    seed, with :func:`fleet_mix_envs` warehouses, behind ``shield``."""
    from sdqn_torchrl.streams import stream_seed
    from sdqn_torchrl.training.env_factory import make_env

    algo = cfg.algo
    device = torch.device(cfg.device)
    mix = [int(n) for n in (getattr(algo, "fleet_mix", None) or [])]
    sizes = mix or [int(cfg.env.num_agvs)]
    warehouses = fleet_mix_envs(cfg.env.num_envs, cfg.env.num_agvs, mix)
    streams = []
    for n, envs in zip(sizes, warehouses):
        if mix:
            sub = copy.deepcopy(cfg)
            sub.env.num_agvs = n
            sub.env.num_envs = envs
            # a seed of its own per fleet size: no two sizes roll out the same job order
            seed = stream_seed("train", cfg.seed + 7 + 1000 * n)
            sized = make_env(sub, envs, seed=seed, device=device)
            if shield != "none":
                sized = add_shield(sized, shield, **shield_kwargs(cfg, shield))
        elif shield != "none":
            sized = add_shield(
                make_env(
                    cfg, cfg.env.num_envs, seed=stream_seed("train", cfg.seed + 7), device=device
                ),
                shield,
                **shield_kwargs(cfg, shield),
            )
        else:
            sized = env
        layout = sized.base_env.layout
        labeller = ExpertLabeller(layout, teacher=algo.teacher, seed=cfg.seed, device=device)
        if algo.teacher == "shortest_path":
            demonstrator = ShortestPathPolicy(
                layout, detour_prob=0.25, seed=cfg.seed, device=device
            )
        else:
            demonstrator = make_teacher(algo.teacher, layout, seed=cfg.seed + 1, device=device)
        streams.append(_FleetStream(n, sized, labeller, demonstrator))
    return streams


def dagger_pretrain(
    cfg,
    env,
    actor,
    net,
    run_state,
    evaluate,
    stop,
    checkpointer,
    bar,
    started,
    log=None,
    bc_state: dict | None = None,
) -> None:
    """Behaviour cloning on teacher-labelled states: teacher demonstrations, then DAgger.

    Round 0 acts with the teacher (``algo.teacher``; the shortest-path teacher with random
    detours, as a demonstrator that also visits blocked states); later rounds act with the
    current greedy network plus ``algo.dagger_epsilon`` random actions, so the network learns the
    teacher's action in the states its own mistakes lead to. With ``algo.dagger_shield`` the
    rollouts execute through that :class:`~sdqn_torchrl.transforms.SafetyFilter` (``pibt``: the
    network's action values are the preference order of the PIBT shield): the learner then
    visits the states of its deployment, and a fleet does not freeze in early-job jams.

    Each round's fresh samples are scored before the network trains on them: ``run_state``
    records the held-out agreement with the teacher (``dagger_exact``, ``dagger_set``) and the
    network's "stay" rate on busy agents (``dagger_stay_rate``; the teacher's own is
    ``teacher_stay_rate``). Stops after ``algo.bc_updates`` updates, or, with
    ``algo.bc_stop_on_finish``, as soon as an evaluation finishes every job.
    """
    algo = cfg.algo
    device = torch.device(cfg.device)
    num_actions = cfg.env.num_actions
    shield = getattr(algo, "dagger_shield", "none")
    if shield not in ("none", "stay", "best_safe", "pibt"):
        raise ValueError(
            f"algo.dagger_shield must be 'none', 'stay', 'best_safe' or 'pibt', got {shield!r}"
        )
    streams = fleet_streams(cfg, env, shield)
    if bc_state is None:
        bc_state = make_bc_state(algo, net, device)
    demo, optimizer = bc_state["demo"], bc_state["optimizer"]
    loss_module = SetImitationLoss(net)
    steps_per_round = max(1, algo.demo_frames // cfg.env.num_envs)
    epsilon = float(getattr(algo, "dagger_epsilon", 0.05))
    rounds = int(run_state.get("dagger_rounds", 0))
    for stream in streams:
        stream.td = stream.env.reset()
    while run_state["bc_updates"] < algo.bc_updates and not stop.requested:
        teacher_round = rounds == 0
        batches = []
        # one vectorised rollout per fleet size (a handful of envs, each batched over its
        # warehouses and agents); their agent-samples go to one buffer for the shared network
        for stream in streams:
            acting = stream.demonstrator if teacher_round else actor
            td = stream.td
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                rollout = []
                for _ in range(steps_per_round):
                    td = acting(td)
                    if teacher_round and shield != "none":
                        _preference_from_action(td, num_actions)
                    td = stream.labeller(td)
                    if (
                        not teacher_round and epsilon > 0
                    ):  # a little exploration off the greedy path
                        action = td.get(ACTION)
                        noise = torch.rand(action.shape, device=device) < epsilon
                        rand = torch.randint(num_actions, noise.shape, device=device)
                        td.set(ACTION, torch.where(noise, rand, action))
                    td, td_next = stream.env.step_and_maybe_reset(td)
                    rollout.append(td)
                    td = td_next
                stream.td = td
                batches.append(torch.stack(rollout, dim=1))
        fresh = torch.cat([agents_to_samples(b, with_expert=True) for b in batches])
        frames = sum(b.numel() for b in batches)
        if not teacher_round:  # scored before training on them: held-out agreement
            score = heldout_agreement(net, fresh.to(device))
            run_state.update(
                dagger_exact=score["exact"],
                dagger_set=score["set"],
                dagger_stay_rate=score["stay_rate"],
            )
        run_state["teacher_stay_rate"] = float((fresh.get("expert_action") == STAY).float().mean())
        # imitation needs no next state: half the memory per sample
        demo.extend(fresh.select("observation", "expert_action", "expert_moves"))
        run_state["frames"] += frames
        updates = min(algo.bc_updates - run_state["bc_updates"], algo.bc_updates_per_round)
        acc = 0.0
        for _ in range(updates):
            _, acc = behaviour_cloning_step(
                net, optimizer, demo.sample().to(device), algo.max_grad_norm, loss_module
            )
            run_state["bc_updates"] += 1
            if stop.requested:
                break
        rounds += 1
        run_state["dagger_rounds"] = rounds
        run_state["wall_clock"] = time.perf_counter() - started
        run_state["bc_accuracy"] = acc
        if log is not None:
            log(
                {
                    f"train/{k}": run_state[k]
                    for k in ("bc_accuracy", "dagger_set", "dagger_exact", "dagger_stay_rate")
                    if k in run_state
                }
            )
        if bar is not None:
            bar.update(frames)
            bar.set_postfix(
                stage="bc",
                bc_upd=run_state["bc_updates"],
                acc=f"{acc:.3f}",
                held=f"{run_state.get('dagger_set', math.nan):.3f}",
                stay=f"{run_state.get('dagger_stay_rate', math.nan):.3f}",
            )
        if (
            run_state["frames"] >= run_state["next_eval"]
            or run_state["bc_updates"] >= algo.bc_updates
        ):
            row = evaluate()
            run_state["next_eval"] = run_state["frames"] + cfg.eval.every_frames
            if getattr(algo, "bc_stop_on_finish", True) and row["finished_fraction"] >= 1.0:
                break  # every evaluation job completed: hand over to DDQN fine-tuning
        checkpointer.save(run_state["frames"])
