"""Run a policy on whole jobs and measure what the paper reports.

The same function evaluates the shortest-path planner, a trained ANN policy and its spiking
conversion: it only needs a TorchRL env whose root keys are the RMFS job keys and a policy module.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["JobMetrics", "evaluate_policy", "intra_op_threads"]

_MIX = 0x9E3779B97F4A7C15 - (1 << 64)  # 64-bit golden-ratio multiplier, as a signed int64


@dataclass
class JobMetrics:
    """Per-job results of :func:`evaluate_policy` (one entry per environment of the batch).

    Attributes:
        completion_degree: pods returned / pods in the job (the paper's metric), in [0, 1].
        finished: the job was completed.
        action_length: the paper's "action length": the sum over AGVs of the actions (waits
            included) each AGV took while it had a task (phase not idle), until the job finished.
            For one AGV it equals ``makespan``; for a fleet it is about ``A`` times larger.
            ``nan`` if unfinished.
        makespan: env steps until the job finished (``nan`` if unfinished).
        moves: executed moves (cell changes) of all AGVs until the job finished, i.e. the
            non-"stay" actions that were not blocked (blocked ones are ``collisions``);
            ``nan`` if unfinished. ``action_length - moves`` is the waiting of busy AGVs.
        collisions: blocked moves over the evaluation.
        safety_overrides: actions replaced by a safety filter (0 without one).
        stuck: the run was stopped early because the policy repeated a state within a leg
            (deterministic policies loop forever then) or made no progress for ``stall_steps``.
        steps: env steps simulated for this job.
        legs_completed: leg targets reached (pod picked up, delivered to a station, returned:
            three legs per pod), summed over AGVs. A partial-progress signal: completion degree
            stays at 0 until a whole pod cycle works, legs show a policy that gets part of it.
        agent_actions: the running ``action_length`` count of every job, finished or not: the
            quantity ``max_agent_actions`` caps (the paper's unfinished 8-AGV run stops at about
            18,000 of them).
        capped: the job was stopped by ``max_agent_actions`` before it finished.
    """

    completion_degree: list[float]
    finished: list[bool]
    action_length: list[float]
    makespan: list[float]
    collisions: list[int]
    safety_overrides: list[int]
    stuck: list[bool]
    steps: list[int]
    legs_completed: list[int] = field(default_factory=list)
    moves: list[float] = field(default_factory=list)
    agent_actions: list[int] = field(default_factory=list)
    capped: list[bool] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        """Means over jobs; action length, makespan and moves over finished jobs (nan if none)."""

        def finished_mean(values: list[float]) -> float:
            done = [v for v, f in zip(values, self.finished) if f]
            return sum(done) / len(done) if done else math.nan

        n = len(self.completion_degree)
        return {
            "jobs": n,
            "completion_degree": sum(self.completion_degree) / n,
            "finished_fraction": sum(self.finished) / n,
            "action_length": finished_mean(self.action_length),
            "makespan": finished_mean(self.makespan),
            "moves": finished_mean(self.moves) if self.moves else math.nan,
            "collisions": sum(self.collisions) / n,
            "safety_overrides": sum(self.safety_overrides) / n,
            "stuck_fraction": sum(self.stuck) / n,
            "legs_completed": sum(self.legs_completed) / n if self.legs_completed else math.nan,
            "agent_actions": sum(self.agent_actions) / n if self.agent_actions else math.nan,
            "capped_fraction": sum(self.capped) / n if self.capped else math.nan,
        }

    def to_dict(self) -> dict:
        return asdict(self)


def _state_hash(td: TensorDictBase, width: int, cells: int) -> torch.Tensor:
    """An int64 fingerprint ``[N]`` of (position, last position) of every agent."""
    pos = td.get(("agents", "position"))
    last = td.get(("agents", "last_position"))
    code = (pos[..., 0] * width + pos[..., 1]) * cells + last[..., 0] * width + last[..., 1]
    h = torch.zeros(code.shape[:-1], dtype=torch.int64, device=code.device)
    for a in range(code.shape[-1]):  # over agents of the fingerprint, not of the env step
        h = (h ^ code[..., a]) * _MIX
    return h


def _has_stateful_shield(env: EnvBase) -> bool:
    """Whether a transform of ``env`` keeps hidden state across steps (the PIBT shield)."""
    transform = getattr(env, "transform", None)
    parts = list(transform) if transform is not None and hasattr(transform, "__iter__") else []
    parts = parts or ([transform] if transform is not None else [])
    return any(getattr(t, "fallback", None) == "pibt" for t in parts)


@contextlib.contextmanager
def intra_op_threads(threads: int | None):
    """``torch.set_num_threads(threads)`` inside the block, the previous value after it.

    Examples:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> with intra_op_threads(1):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    if threads is None:
        yield
        return
    if int(threads) < 1:
        raise ValueError(f"threads must be a positive number of threads or None, got {threads}")
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    max_steps: int | None = None,
    detect_cycles: bool = True,
    stall_steps: int | None = None,
    seed: int | None = None,
    progress: bool = False,
    max_agent_actions: int | None = None,
    threads: int | None = None,
) -> JobMetrics:
    """Run ``policy`` on one fresh job per environment of ``env`` until every job ends.

    A job ends when it is finished, when the env's episode ends (``done``: truncation, or a
    collision limit of a transform), or when it is detected as stuck. Stuck detection matters: a
    blocked move leaves the whole state unchanged, so a deterministic policy that picks one wrong
    greedy action repeats it forever. With ``detect_cycles`` (for deterministic policies) a job
    stops as soon as the agents' (position, last position) state repeats within a leg (between
    two goal events of that warehouse); independently, ``stall_steps`` steps without any goal
    event stop it (default: ``20 * H * W``).

    Two caps bound a job, as in the paper (whose unfinished 8-AGV run stops at about 18,000
    AGV actions, ~2,250 env steps): ``max_steps`` env steps, and ``max_agent_actions`` actions
    summed over the AGVs that have a task (the running ``action_length``). A job is stopped
    after the first step at which that sum reaches ``max_agent_actions`` (it may pass it by
    fewer than ``A`` actions: all AGVs act in one step).

    Args:
        env: an :class:`~sdqn_torchrl.envs.RMFSEnv`, possibly inside a ``TransformedEnv``.
        policy: a module writing ``("agents", "action")``; run in deterministic
            (greedy) exploration mode.
        max_steps: step budget (default: the env's ``max_steps``).
        detect_cycles: stop repeating jobs early (only valid for deterministic policies).
            Ignored (off) when ``env`` executes through a PIBT shield
            (``SafetyFilter(fallback="pibt")``): its priorities are hidden state, so a repeated
            (position, last position) state need not repeat the joint move.
        stall_steps: steps without progress after which a job is stopped.
        seed: reseeds the env before the reset (fresh, reproducible jobs).
        progress: show a tqdm bar.
        max_agent_actions: cap on the summed actions of busy AGVs per job (``None``: no cap;
            the training configs' ``eval.max_agent_actions`` defaults to 18,000).
        threads: torch's intra-op threads while the jobs run, restored afterwards (``None``:
            leave them). An evaluation runs the network on a few warehouses per step: one
            thread is about as fast as two on an idle machine, and two collapse when another
            process keeps a core busy (each small kernel waits for its descheduled OpenMP
            worker), so the training configs pass ``eval.threads`` (default 1).

    Returns:
        :class:`JobMetrics`.

    Examples:
        >>> from sdqn_torchrl.envs import RMFSEnv, WarehouseLayout
        >>> from sdqn_torchrl.modules import ShortestPathPolicy
        >>> layout = WarehouseLayout.grid(2, 2, start_cells=1)  # 7x7, 16 pods: a short job
        >>> env = RMFSEnv(layout, num_agvs=1, batch_size=[2], seed=0)
        >>> metrics = evaluate_policy(env, ShortestPathPolicy(env.layout))
        >>> metrics.summary()["completion_degree"]
        1.0
    """
    base = env.base_env if hasattr(env, "base_env") else env
    layout = base.layout
    height, width = layout.shape
    cells = height * width
    num_pods = layout.num_pods
    max_steps = int(max_steps if max_steps is not None else base.max_steps)
    stall_steps = int(stall_steps if stall_steps is not None else 20 * cells)
    if max_agent_actions is not None and max_agent_actions < 1:
        raise ValueError(
            f"max_agent_actions must be a positive number of agent actions or None (no cap), "
            f"got {max_agent_actions}"
        )
    window = 5 * cells + 1  # one AGV has at most 5 * cells (position, last position) states
    detect_cycles = detect_cycles and not _has_stateful_shield(env)

    # small-batch rollouts: threads are set for the jobs and restored afterwards
    with intra_op_threads(threads):
        if seed is not None:
            env.set_seed(seed)
        td = env.reset()
        batch = td.batch_size
        n = batch.numel()
        dev = td.device if td.device is not None else torch.device("cpu")
        flat = lambda t: t.reshape(n, -1)  # noqa: E731

        active = torch.ones(n, dtype=torch.bool, device=dev)
        finished = torch.zeros(n, dtype=torch.bool, device=dev)
        stuck = torch.zeros(n, dtype=torch.bool, device=dev)
        action_length = torch.zeros(n, dtype=torch.int64, device=dev)
        makespan = torch.zeros(n, dtype=torch.int64, device=dev)
        collisions = torch.zeros(n, dtype=torch.int64, device=dev)
        overrides = torch.zeros(n, dtype=torch.int64, device=dev)
        steps = torch.zeros(n, dtype=torch.int64, device=dev)
        legs = torch.zeros(n, dtype=torch.int64, device=dev)
        moves = torch.zeros(n, dtype=torch.int64, device=dev)
        capped = torch.zeros(n, dtype=torch.bool, device=dev)
        since_goal = torch.zeros(n, dtype=torch.int64, device=dev)
        returned = flat(td.get("pods_returned"))[:, 0].clone()
        history = torch.full((n, window), -1, dtype=torch.int64, device=dev)
        hist_len = torch.zeros(n, dtype=torch.int64, device=dev)
        has_overrides = "safety_overrides" in td.keys()

        iterator = range(max_steps)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc="evaluate", leave=False)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in iterator:
                busy = flat(td.get(("agents", "phase"))) != PHASE_IDLE  # [n, A]
                before = td.get(("agents", "position"))
                td = policy(td)
                td = env.step(td)
                nxt = td.get("next")
                goals = flat(nxt.get(("agents", "goal_reached")))
                goal = goals.any(-1)
                legs += torch.where(active, goals.sum(-1), 0)
                coll = flat(nxt.get(("agents", "collision"))).sum(-1)
                collisions += torch.where(active, coll, 0)
                action_length += torch.where(active, busy.sum(-1), 0)
                moved = (nxt.get(("agents", "position")) != before).any(-1)
                moves += torch.where(active, flat(moved).sum(-1), 0)
                steps += active.long()
                if has_overrides:
                    overrides = torch.where(
                        active, flat(nxt.get("safety_overrides"))[:, 0], overrides
                    )
                returned = torch.where(active, flat(nxt.get("pods_returned"))[:, 0], returned)
                just_finished = active & (returned >= num_pods)
                finished |= just_finished
                makespan = torch.where(just_finished, steps, makespan)
                ended = flat(nxt.get("done")).any(-1) & active
                since_goal = torch.where(goal, 0, since_goal + 1)
                # within-leg cycle detection on the post-step state
                if detect_cycles:
                    h = _state_hash(nxt, width, cells)
                    hist_len = torch.where(goal, 0, hist_len)
                    seen = (
                        (history == h.unsqueeze(-1))
                        & (torch.arange(window, device=dev) < hist_len.unsqueeze(-1))
                    ).any(-1)
                    slot = (hist_len % window).unsqueeze(-1)
                    history.scatter_(1, slot, h.unsqueeze(-1))
                    hist_len = hist_len + 1
                    repeat = seen & active & ~goal
                else:
                    repeat = torch.zeros_like(active)
                newly_stuck = active & ~just_finished & (repeat | (since_goal >= stall_steps))
                stuck |= newly_stuck
                if max_agent_actions is not None:
                    capped |= active & ~just_finished & (action_length >= max_agent_actions)
                active = active & ~just_finished & ~ended & ~newly_stuck & ~capped
                if not bool(active.any()):
                    break
                td = step_mdp(td, exclude_action=True)

        nan = float("nan")
        return JobMetrics(
            completion_degree=(returned.float() / num_pods).tolist(),
            finished=finished.tolist(),
            action_length=[
                float(a) if f else nan for a, f in zip(action_length.tolist(), finished)
            ],
            makespan=[float(m) if f else nan for m, f in zip(makespan.tolist(), finished)],
            collisions=collisions.tolist(),
            safety_overrides=overrides.tolist(),
            stuck=stuck.tolist(),
            steps=steps.tolist(),
            legs_completed=legs.tolist(),
            moves=[float(m) if f else nan for m, f in zip(moves.tolist(), finished)],
            agent_actions=action_length.tolist(),
            capped=capped.tolist(),
        )
