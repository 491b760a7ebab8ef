"""Run a policy on whole jobs and measure what the paper reports.

The same function evaluates the shortest-path planner, a trained ANN policy and its spiking
conversion: it only needs a TorchRL env whose root keys are the RMFS job keys and a policy module.
Next to the paper's metrics it reports the lifelong-MAPF ones (legs finished per step, pods per
hour, the planner's time per step and per agent, misses of a planning-time budget).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from sdqn_torchrl._phases import PHASE_IDLE

__all__ = ["SECONDS_PER_STEP", "JobMetrics", "evaluate_policy", "intra_op_threads"]

# splitmix64's finaliser multipliers, as signed int64
_MIX1 = 0xBF58476D1CE4E5B9 - (1 << 64)
_MIX2 = 0x94D049BB133111EB - (1 << 64)
#: steps between two checks whether every job has ended (each check reads a device flag)
_CHECK_EVERY = 8
#: default seconds of one env step for pods per hour (the League of Robot Runners' step)
SECONDS_PER_STEP = 1.0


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
        legs_per_step: ``legs_completed`` per step of the job's clock (``steps`` plus
            ``wait_steps``): the lifelong-MAPF throughput (tasks finished per timestep).
        pods_per_hour: pods returned per hour of the job's clock at ``seconds_per_step``.
        budget_misses: planner calls over ``max_planner_ms`` while the job ran (0 without a
            budget).
        wait_steps: steps every AGV of the job waited for late plans (see ``max_planner_ms``
            of :func:`evaluate_policy`); they count in the clock of the two rates above, not in
            ``steps``, ``makespan`` or ``action_length``.
        seconds_per_step: the wall-clock length of one env step the rates assume.
        planner_ms_per_step: mean milliseconds of one policy call (all jobs of the batch in one
            call; the first call, which may compile or allocate, excluded). A shield runs inside
            ``env.step`` and is not included. Wall clock: differs between runs.
        planner_ms_per_agent: ``planner_ms_per_step`` per planned agent (jobs x AGVs).
        planner_first_call_ms: the first policy call (the planner's preprocessing).
        max_planner_ms: the planning-time budget of the run, or ``None``.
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
    legs_per_step: list[float] = field(default_factory=list)
    pods_per_hour: list[float] = field(default_factory=list)
    budget_misses: list[int] = field(default_factory=list)
    wait_steps: list[int] = field(default_factory=list)
    seconds_per_step: float = SECONDS_PER_STEP
    planner_ms_per_step: float = math.nan
    planner_ms_per_agent: float = math.nan
    planner_first_call_ms: float = math.nan
    max_planner_ms: float | None = None

    def summary(self) -> dict[str, float]:
        """Means over jobs; action length, makespan and moves over finished jobs (nan if none).

        Every entry is a function of the jobs and the policy (the same seed gives the same
        summary), except the budget's ``budget_misses`` and ``wait_steps`` and, through them,
        the two rates; these appear only when a budget was set. Timings: :meth:`timing`.
        """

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
            "legs_per_step": sum(self.legs_per_step) / n if self.legs_per_step else math.nan,
            "pods_per_hour": sum(self.pods_per_hour) / n if self.pods_per_hour else math.nan,
        } | (
            {
                "budget_misses": sum(self.budget_misses) / n,
                "wait_steps": sum(self.wait_steps) / n,
            }
            if self.max_planner_ms is not None and self.budget_misses
            else {}
        )

    def timing(self) -> dict[str, float]:
        """The planner's wall-clock times (milliseconds; they differ between runs)."""
        return {
            "planner_ms_per_step": self.planner_ms_per_step,
            "planner_ms_per_agent": self.planner_ms_per_agent,
            "planner_first_call_ms": self.planner_first_call_ms,
        }

    def to_dict(self) -> dict:
        return asdict(self)


def _shift_right(x: torch.Tensor, bits: int) -> torch.Tensor:
    """Logical right shift of int64 ``x`` (torch's ``>>`` is arithmetic: mask the sign fill)."""
    return (x >> bits) & ((1 << (64 - bits)) - 1)


def _mix(x: torch.Tensor) -> torch.Tensor:
    """splitmix64's finaliser: a bijection of int64 whose outputs look independent."""
    x = (x ^ _shift_right(x, 30)) * _MIX1
    x = (x ^ _shift_right(x, 27)) * _MIX2
    return x ^ _shift_right(x, 31)


def _state_hash(
    td: TensorDictBase, weights: torch.Tensor, agent: torch.Tensor, leg: torch.Tensor
) -> torch.Tensor:
    """An int64 fingerprint ``[N]`` of (position, last position) of every agent, and ``leg``.

    Each (agent, state) pair is mixed on its own and the mixed values are summed (wrapping),
    so the fingerprint costs a few element-wise ops over all agents at once: equal states give
    equal fingerprints, different ones collide with probability about ``2**-64``. ``weights``
    (int64 ``[2, 2]``) turn a (position, last position) pair into one state code, ``agent`` is
    ``arange(A)``; ``leg`` (int64 ``[N]``, the goal events so far) shifts the sum, so states of
    earlier legs do not match the current leg's.
    """
    pos = td.get(("agents", "position"))
    last = td.get(("agents", "last_position"))
    code = (pos * weights[0]).sum(-1) + (last * weights[1]).sum(-1)
    key = code.reshape(leg.shape[0], -1) * agent.shape[0] + agent
    return _mix(key).sum(-1) + leg * _MIX1


def _synchronize(device: torch.device) -> None:
    """Wait for ``device``'s queued kernels (a time budget needs the policy's real time)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elif device.type == "mps":
        torch.mps.synchronize()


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
    seconds_per_step: float = SECONDS_PER_STEP,
    max_planner_ms: float | None = None,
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

    **Lifelong metrics.** Legs (tasks: pick up, deliver, return) finished per step and pods
    returned per hour at ``seconds_per_step``, per job; the policy's milliseconds per call and
    per planned agent. With ``max_planner_ms``, a call over the budget is a *miss* and follows
    the League of Robot Runners' rule that a late step makes every robot wait: a plan that takes
    ``t`` ms is ready after ``ceil(t / max_planner_ms)`` budgets, so every AGV of every running
    job waits ``ceil(t / max_planner_ms) - 1`` steps before it executes. A step in which every
    AGV waits changes no cell, load or task, so the waits are not simulated: they are added to
    the job's clock (``wait_steps``), which the two rates divide by, while ``steps``,
    ``makespan`` and ``action_length`` stay the simulated ones (and the trajectory stays a
    function of the seed). The first call is the planner's preprocessing (compilation, tables),
    which the competition budgets separately: it is reported, neither timed per step nor
    counted against the budget.

    Bookkeeping runs on tensors on the env's device: every metric is accumulated there and read
    back once, after the loop; whether all jobs have ended is checked every few steps (the
    extra steps of the batch after the last job's end count for no job).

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
        seconds_per_step: wall-clock seconds of one env step for ``pods_per_hour`` (default
            :data:`SECONDS_PER_STEP`, 1 s: the competition's step, one cell move per AGV).
        max_planner_ms: planning-time budget per step in milliseconds, or ``None`` (no budget).
            On an accelerator the device is synchronised after each policy call, so that the
            budget sees the policy's real time (without a budget the timing is the host's).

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
        >>> metrics.summary()["legs_per_step"] > 0
        True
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
    if max_planner_ms is not None and not max_planner_ms > 0:
        raise ValueError(
            f"max_planner_ms must be a positive budget in milliseconds or None, got "
            f"{max_planner_ms}"
        )
    if not seconds_per_step > 0:
        raise ValueError(f"seconds_per_step must be positive, got {seconds_per_step}")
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
        agents = td.get(("agents", "position")).shape[-2]

        active = torch.ones(n, dtype=torch.bool, device=dev)
        finished = torch.zeros(n, dtype=torch.bool, device=dev)
        stuck = torch.zeros(n, dtype=torch.bool, device=dev)
        capped = torch.zeros(n, dtype=torch.bool, device=dev)
        # per job: legs, collisions, busy-agent actions, moves, steps (one add per step)
        counts = torch.zeros(n, 5, dtype=torch.int64, device=dev)
        one = torch.ones(n, 1, dtype=torch.int64, device=dev)
        overrides = torch.zeros(n, dtype=torch.int64, device=dev)
        since_goal = torch.zeros(n, dtype=torch.int64, device=dev)
        misses = torch.zeros(n, dtype=torch.int64, device=dev)
        wait_steps = torch.zeros(n, dtype=torch.int64, device=dev)
        returned = flat(td.get("pods_returned"))[:, 0].clone()
        history = torch.full((n, window), -1, dtype=torch.int64, device=dev)
        hist_len = torch.zeros(n, dtype=torch.int64, device=dev)
        leg = torch.zeros(n, dtype=torch.int64, device=dev)
        # state code (row * W + col) * cells + last_row * W + last_col, as two dot products
        weights = torch.tensor([[width * cells, cells], [width, 1]], device=dev)
        agent = torch.arange(agents, dtype=torch.int64, device=dev)
        has_overrides = "safety_overrides" in td.keys()
        policy_seconds, first_call_seconds, calls = 0.0, math.nan, 0

        iterator = range(max_steps)
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc="evaluate", leave=False)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for step in iterator:
                busy = flat(td.get(("agents", "phase"))) != PHASE_IDLE  # [n, A]
                before = td.get(("agents", "position"))
                tic = time.perf_counter()
                td = policy(td)
                if max_planner_ms is not None:
                    _synchronize(dev)
                seconds = time.perf_counter() - tic
                if calls:
                    policy_seconds += seconds
                    if max_planner_ms is not None and 1e3 * seconds > max_planner_ms:
                        waits = math.ceil(1e3 * seconds / max_planner_ms) - 1
                        misses += active
                        wait_steps += active * waits
                else:
                    first_call_seconds = seconds
                calls += 1
                td = env.step(td)
                nxt = td.get("next")
                goals = flat(nxt.get(("agents", "goal_reached")))
                goal = goals.any(-1)
                moved = flat((nxt.get(("agents", "position")) != before).any(-1))
                per_agent = torch.stack(
                    [goals, flat(nxt.get(("agents", "collision"))), busy, moved], 1
                )
                counts += torch.where(
                    active.unsqueeze(-1), torch.cat([per_agent.sum(-1), one], -1), 0
                )
                if has_overrides:
                    overrides = torch.where(
                        active, flat(nxt.get("safety_overrides"))[:, 0], overrides
                    )
                returned = torch.where(active, flat(nxt.get("pods_returned"))[:, 0], returned)
                just_finished = active & (returned >= num_pods)
                finished |= just_finished
                live = active & ~just_finished  # still running after this step, unless stopped
                ended = flat(nxt.get("done")).any(-1)
                since_goal = torch.where(goal, 0, since_goal + 1)
                # within-leg cycle detection on the post-step state
                if detect_cycles:
                    # the leg enters the fingerprint: earlier legs' entries do not match
                    leg += goal
                    h = _state_hash(nxt, weights, agent, leg)
                    hist_len = torch.where(goal, 0, hist_len)
                    seen = (history == h.unsqueeze(-1)).any(-1)
                    slot = (hist_len % window).unsqueeze(-1)
                    history.scatter_(1, slot, h.unsqueeze(-1))
                    hist_len = hist_len + 1
                    stop = (seen & ~goal) | (since_goal >= stall_steps)
                else:
                    stop = since_goal >= stall_steps
                newly_stuck = live & stop
                stuck |= newly_stuck
                if max_agent_actions is not None:
                    capped |= live & (counts[:, 2] >= max_agent_actions)
                active = live & ~ended & ~newly_stuck & ~capped
                if (step + 1) % _CHECK_EVERY == 0 and not bool(active.any()):
                    break
                td = step_mdp(td, exclude_action=True)

        # a job stops counting when it finishes, so its steps are its makespan
        legs, collisions, action_length, moves, steps = counts.unbind(-1)
        clock = (steps + wait_steps).double()
        nan = torch.tensor(math.nan, dtype=torch.float64, device=dev)
        busy_calls = max(calls - 1, 1)
        planner_ms = 1e3 * (policy_seconds / busy_calls if calls > 1 else first_call_seconds)
        return JobMetrics(
            completion_degree=(returned.float() / num_pods).tolist(),
            finished=finished.tolist(),
            action_length=torch.where(finished, action_length.double(), nan).tolist(),
            makespan=torch.where(finished, steps.double(), nan).tolist(),
            collisions=collisions.tolist(),
            safety_overrides=overrides.tolist(),
            stuck=stuck.tolist(),
            steps=steps.tolist(),
            legs_completed=legs.tolist(),
            moves=torch.where(finished, moves.double(), nan).tolist(),
            agent_actions=action_length.tolist(),
            capped=capped.tolist(),
            legs_per_step=torch.where(clock > 0, legs / clock, nan).tolist(),
            pods_per_hour=torch.where(
                clock > 0, returned.double() * 3600.0 / (clock * seconds_per_step), nan
            ).tolist(),
            budget_misses=misses.tolist(),
            wait_steps=wait_steps.tolist(),
            seconds_per_step=float(seconds_per_step),
            planner_ms_per_step=planner_ms,
            planner_ms_per_agent=planner_ms / (n * agents),
            planner_first_call_ms=1e3 * first_call_seconds,
            max_planner_ms=None if max_planner_ms is None else float(max_planner_ms),
        )
