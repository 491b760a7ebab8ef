"""The behaviour-cloning stage of guided training: teacher demonstrations, then DAgger rounds.

:func:`dagger_pretrain` is stage 0 of ``algo=ddqn_guided`` (:func:`~sdqn_torchrl.training.train_dqn`):
round 0 acts with the teacher, later rounds with the learner's own greedy network (optionally
executed through a shield), every visited state labelled by the planner
(:class:`~sdqn_torchrl.training.guided.ExpertLabeller`) and learned with the set-valued
:class:`~sdqn_torchrl.training.imitation.SetImitationLoss`. :func:`fleet_streams` gives the
rollout envs of each fleet size (``algo.fleet_mix``).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sdqn_torchrl._moves import STAY
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.training.guided import (
    ACTION,
    ACTION_VALUE,
    ExpertLabeller,
    add_shield,
    agents_to_samples,
    make_teacher,
    shield_kwargs,
)
from sdqn_torchrl.training.imitation import SetImitationLoss, behaviour_cloning_step

__all__ = [
    "dagger_pretrain",
    "fleet_mix_envs",
    "fleet_streams",
    "heldout_agreement",
    "make_bc_state",
]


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
    cfg: Any,
    env,
    actor: nn.Module,
    net: nn.Module,
    run: Any,
    evaluate: Callable[[], dict],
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

    ``run`` is the run's :class:`~sdqn_torchrl.training.loop.TrainingRun` (counters in
    ``run.run_state``, stop signal, checkpointer, logger, progress bar); ``evaluate()`` scores
    the network on the validation jobs.
    """
    run_state, stop, checkpointer, bar = run.run_state, run.stop, run.checkpointer, run.bar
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
        run_state["wall_clock"] = run.elapsed()
        run_state["bc_accuracy"] = acc
        run.log(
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
