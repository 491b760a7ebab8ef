"""Training throughput of the DQN stack, today's fp32 path and the fast path side by side.

Builds the objects ``train_dqn`` builds for each ``paper_*`` preset (Hydra's composed config:
``make_env`` with CL, shaping and bool planes; ``PaperQNet`` in channels_last; ``QValueActor`` +
``EGreedyModule``; torchrl ``Collector``; ``TensorDictPrioritizedReplayBuffer``;
``DQNLoss(double_dqn=True)`` + ``HardUpdate`` + Adam) three times:

* **before**: the training path before issue 15: fp32, contiguous (NCHW) weights and inputs,
  for-loop Adam, the collection policy a plain ``TensorDictSequential`` (the collector's
  ``no_grad``), glibc's default malloc settings;
* **fp32**: today's code with ``precision=fp32``: channels_last, fused Adam, ``no_grad`` policy,
  ``allocator=auto`` (:mod:`~sdqn_torchrl.training.allocator`);
* **fast**: ``precision=auto`` resolved on this machine (bf16 on a CPU with AMX /
  AVX-512-BF16: weights cast per call, oneDNN conv+ReLU fusion, the 1x1 head as GEMMs,
  small-map weight gradients as convolutions), the policy an
  :class:`~sdqn_torchrl.training.InferencePolicy`, ``allocator=auto``: what ``train_dqn`` runs
  by default now.

Each path lives in a process of its own (malloc settings are per process); the parent tells
them in turn what to time, so only one runs at a time.

The same env code for all. It times the two halves of the loop, alternating the paths in
``--rounds`` rounds so that all see the same machine load:

* collection: ``Collector`` batches of ``frames_per_batch`` frames (env step + transforms +
  epsilon-greedy forward + the per-AGV sample flattening + ``buffer.extend``), frames/s;
* update: exactly ``train_dqn``'s ``dqn_update``: PER sample -> DQNLoss forward (online and target
  network, Double DQN) -> backward -> grad clip -> Adam -> target update -> priority update,
  updates/s at each batch size.

The training loop's rate follows: with ``u`` updates per ``F``-frame batch,
``frames/s = F / (F / collect_fps + u / updates_per_s)``. Wall clock and process CPU time are
both reported: on a shared machine CPU time is what the run would take on a core of its own
(with one thread). A per-stage breakdown of one update at the preset's batch size says where the
time goes. Writes ``results/bench_training.md``.

``--collector single multi_async ...`` measures instead the training loop itself per collector
kind (issue 18; ``train_loop_rate``): wall-clock frames/s and updates/s of ``train_dqn``'s DQN
loop (no evaluation) with the same updates per frame, into ``--out-collectors``.

Run: ``python benchmarks/bench_training.py`` (``--quick`` for a smoke run, ``--help``).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from _common import load_average
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType
from torchrl.modules import EGreedyModule

from sdqn_torchrl.training.allocator import configure_allocator
from sdqn_torchrl.training.dqn import (
    agents_to_samples,
    build_dqn_objective,
    build_qnet,
    build_replay_buffer,
    dqn_update,
    make_qvalue_actor,
)
from sdqn_torchrl.training.env_factory import make_env, observation_channels
from sdqn_torchrl.training.inference import InferencePolicy
from sdqn_torchrl.training.precision import resolve_precision

CONF = Path(__file__).resolve().parents[1] / "conf"
PATHS = ("before", "fp32", "fast")


def preset(agvs: int) -> Any:
    """The composed Hydra config of ``experiment=paper_{agvs}agv``."""
    from hydra import compose, initialize_config_dir

    from sdqn_torchrl.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"experiment=paper_{agvs}agv"])


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


@dataclass
class Setup:
    """One path's collector, replay buffer, network and objective for one preset."""

    name: str
    precision: str
    cfg: Any
    net: Any
    collector: Any
    it: Any
    buffer: Any
    loss: Any
    target: Any
    optimizer: Any
    collect: list = field(default_factory=lambda: [0, 0.0, 0.0])  # frames, wall, cpu
    updates: dict = field(default_factory=dict)  # batch size -> [n, wall, cpu]


def build(cfg: Any, path: str, channels_last: bool | None = None) -> Setup:
    precision = resolve_precision("auto", "cpu") if path == "fast" else "fp32"
    if channels_last is None:
        channels_last = path != "before"
    torch.manual_seed(0)
    env = make_env(cfg, cfg.env.num_envs, seed=0)
    net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, env.base_env.layout.shape)
    if channels_last:
        net.channels_last_()
    net.set_precision(precision)
    actor = make_qvalue_actor(net, cfg.env.num_actions)
    egreedy = EGreedyModule(
        env.full_action_spec_unbatched, eps_init=0.1, eps_end=0.1, action_key=("agents", "action")
    )
    policy_cls = InferencePolicy if path == "fast" else TensorDictSequential
    collector = Collector(
        env,
        policy_cls(actor, egreedy),
        frames_per_batch=cfg.algo.frames_per_batch,
        total_frames=-1,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,
    )
    collector.set_seed(0)
    buffer = build_replay_buffer(cfg.algo, "cpu")
    it = iter(collector)
    for _ in range(max(20, 4096 // cfg.algo.frames_per_batch)):  # warm-up and a buffer to sample
        buffer.extend(agents_to_samples(next(it)))
    value = make_qvalue_actor(net, cfg.env.num_actions, multi_agent=False)
    if path == "before":  # torchrl's QValueActor in the loss (FlatQValueActor: issue 18)
        from torchrl.data import Categorical
        from torchrl.modules import QValueActor

        value = QValueActor(
            net,
            in_keys=["observation"],
            spec=Categorical(cfg.env.num_actions),
            action_space="categorical",
        )
    loss, target, optimizer = build_dqn_objective(cfg.algo, value)
    if path == "before":  # the for-loop Adam of the code before issue 15
        optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.algo.lr)
    return Setup(path, precision, cfg, net, collector, it, buffer, loss, target, optimizer)


def time_collect(s: Setup, batches: int) -> None:
    w0, c0 = _clock()
    frames = 0
    for _ in range(batches):
        batch = next(s.it)
        frames += batch.numel()
        s.buffer.extend(agents_to_samples(batch))
    w1, c1 = _clock()
    s.collect[0] += frames
    s.collect[1] += w1 - w0
    s.collect[2] += c1 - c0


def _update(s: Setup, bs: int) -> None:
    # exactly train_dqn's update step, at batch size bs
    dqn_update(s.buffer.sample(bs), s.cfg.algo, s.net, s.loss, s.optimizer, s.target, s.buffer)


def time_updates(s: Setup, bs: int, n: int) -> None:
    for _ in range(2):
        _update(s, bs)
    w0, c0 = _clock()
    for _ in range(n):
        _update(s, bs)
    w1, c1 = _clock()
    acc = s.updates.setdefault(bs, [0, 0.0, 0.0])
    acc[0] += n
    acc[1] += w1 - w0
    acc[2] += c1 - c0


def breakdown(s: Setup, bs: int, n: int) -> dict[str, float]:
    """CPU ms per update in each stage of ``dqn_update`` (same calls, timed one by one)."""
    from torch import nn

    stages: dict[str, float] = {}

    def tick(key: str, t0: float) -> float:
        t = time.process_time()
        stages[key] = stages.get(key, 0.0) + t - t0
        return t

    for _ in range(n):
        t = time.process_time()
        sample = s.buffer.sample(bs)
        t = tick("PER sample", t)
        loss = s.loss(sample)["loss"]
        t = tick("loss forward (3 net passes)", t)
        s.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t = tick("backward", t)
        nn.utils.clip_grad_norm_(s.loss.parameters(), s.cfg.algo.max_grad_norm)
        s.optimizer.step()
        t = tick("clip + Adam", t)
        s.target.step()
        s.buffer.update_tensordict_priority(sample)
        tick("target + priorities", t)
    return {k: 1e3 * v / n for k, v in stages.items()}


#: malloc settings of each path's process: the code before issue 15 ran with glibc's defaults;
#: today's ``train_dqn`` sets ``allocator=auto`` whatever the precision
#: (:mod:`sdqn_torchrl.training.allocator`)
ALLOCATOR = {"before": "system", "fp32": "auto", "fast": "auto"}


def _path_worker(conn: Any, agvs: int, path: str, threads: int) -> None:
    """One path's :class:`Setup` in a process of its own, timing what the parent asks for."""
    from sdqn_torchrl.training.allocator import configure_allocator

    torch.set_num_threads(threads)
    configure_allocator(ALLOCATOR[path])
    s = build(preset(agvs), path)
    while True:
        cmd, *rest = conn.recv()
        if cmd == "collect":
            time_collect(s, *rest)
        elif cmd == "updates":
            time_updates(s, *rest)
        elif cmd == "breakdown":
            conn.send(breakdown(s, *rest))
            continue
        elif cmd == "result":
            conn.send((s.precision, s.collect, s.updates))
            continue
        else:
            s.collector.shutdown()
            conn.send(None)
            return
        conn.send(None)


class PathProcess:
    """A worker process holding one path; :meth:`call` runs one command and waits for it, so
    the paths take turns on the machine exactly as they did in one process."""

    def __init__(self, agvs: int, path: str, threads: int) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_path_worker, args=(child, agvs, path, threads))
        self.proc.start()

    def call(self, *cmd: Any) -> Any:
        self.conn.send(cmd)
        return self.conn.recv()

    def close(self) -> None:
        self.call("stop")
        self.proc.join()


def layout_table(cfg: Any, n: int, rounds: int) -> list[tuple[str, str, float]]:
    """updates/s (CPU) at the preset batch size for fp32/bf16 x contiguous/channels_last."""
    setups = {}
    for precision in ("fp32", "fast"):
        for cl in (False, True):
            s = build(cfg, precision, channels_last=cl)
            s.collector.shutdown()
            setups[(s.precision, "channels_last" if cl else "contiguous")] = s
    for _ in range(rounds):
        for s in setups.values():
            time_updates(s, cfg.algo.batch_size, n)
    return [(p, fmt, s.updates[cfg.algo.batch_size]) for (p, fmt), s in setups.items()]


#: the learner's per-batch work in ``train_loop_rate``, timed one by one (CPU ms per batch)
STAGES = ("hand-over", "epsilon + counters", "samples + replay", "updates", "weight push")
#: ``before``: the learner's per-batch code before issue 18's fourth round (torchrl's
#: ``EGreedyModule.step``, torchrl's ``QValueActor`` as the loss's value network, weights
#: extracted from the policy at every push); ``after``: today's ``train_dqn`` pieces
LEARNERS = ("before", "after")


def train_loop_rate(
    cfg: Any, kind: str, batches: int, warmup: int, workers: int, learner: str = "after"
) -> dict:
    """Frames/s and updates/s of ``train_dqn``'s DQN loop with ``collector=kind``.

    The loop of :func:`~sdqn_torchrl.training.train_dqn` without evaluation and checkpoints
    (which stay on the learner and cost the same for every kind): collector batch -> epsilon
    step -> per-AGV samples -> replay -> ``updates_per_batch`` DQN updates -> weights pushed to
    the workers (every ``collector.push_every`` batches). ``warmup`` batches (worker start-up,
    a replay buffer to sample from) are not timed. CPU time: the learner's process (also per
    stage of :data:`STAGES`), and the workers' (children, counted once they exited) where the
    collector runs them. ``learner`` (:data:`LEARNERS`) picks the learner's code.
    """
    import resource

    from torchrl.data import Categorical
    from torchrl.modules import QValueActor

    from sdqn_torchrl.training.collectors import (
        collector_kind,
        make_collector,
        policy_weights,
        push_every,
        push_weights,
    )
    from sdqn_torchrl.training.dqn import seed_everything
    from sdqn_torchrl.training.exploration import BatchedEGreedyModule

    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, got {learner!r}")
    before = learner == "before"
    cfg.collector.name = kind
    cfg.collector.num_workers = workers if kind != "single" else 1
    seed_everything(0)
    precision = resolve_precision("auto", "cpu")
    env = make_env(cfg, cfg.env.num_envs, seed=0) if kind == "single" else None
    shape_env = env if env is not None else make_env(cfg, 1, seed=0)
    num_actions = cfg.env.num_actions
    net = build_qnet(cfg, observation_channels(cfg), num_actions, shape_env.base_env.layout.shape)
    net.channels_last_(weights=collector_kind(cfg) != "distributed").set_precision(precision)
    egreedy = (EGreedyModule if before else BatchedEGreedyModule)(
        shape_env.full_action_spec_unbatched,
        eps_init=1.0,
        eps_end=0.05,
        annealing_num_steps=10_000,
        action_key=("agents", "action"),
    )
    policy = InferencePolicy(make_qvalue_actor(net, num_actions), egreedy)
    if before:
        value = QValueActor(
            net, in_keys=["observation"], spec=Categorical(num_actions), action_space="categorical"
        )
    else:
        value = make_qvalue_actor(net, num_actions, multi_agent=False)
    loss, target, optimizer = build_dqn_objective(cfg.algo, value)
    buffer = build_replay_buffer(cfg.algo, "cpu")
    algo = cfg.algo
    collector = make_collector(cfg, policy, env, seed=0)
    weights = None if before else policy_weights(policy)
    every = push_every(cfg)
    frames = updates = 0
    stages = dict.fromkeys(STAGES, 0.0)
    t0 = c0 = None
    it = iter(collector)
    for i in range(warmup + batches):
        if i == warmup:
            frames = updates = 0
            stages = dict.fromkeys(STAGES, 0.0)
            t0, c0 = _clock()
        t = time.process_time()
        batch = next(it)
        t1 = time.process_time()
        stages["hand-over"] += t1 - t
        frames += batch.numel()
        int(batch.get(("next", "done")).sum())  # train_dqn's episode counter
        egreedy.step(batch.numel())
        t2 = time.process_time()
        stages["epsilon + counters"] += t2 - t1
        buffer.extend(agents_to_samples(batch))
        t3 = time.process_time()
        stages["samples + replay"] += t3 - t2
        if len(buffer) >= algo.batch_size:
            for _ in range(algo.updates_per_batch):
                dqn_update(buffer.sample(), algo, net, loss, optimizer, target, buffer)
                updates += 1
        t4 = time.process_time()
        stages["updates"] += t4 - t3
        if (i + 1) % every == 0:
            if before:
                collector.update_policy_weights_()
            else:
                push_weights(collector, weights)
        stages["weight push"] += time.process_time() - t4
    wall, cpu = _clock()
    wall, cpu = wall - t0, cpu - c0
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    collector.shutdown()
    children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker_cpu = (children1.ru_utime + children1.ru_stime) - (
        children0.ru_utime + children0.ru_stime
    )
    return {
        "kind": kind,
        "learner": learner,
        "workers": cfg.collector.num_workers if kind != "single" else 0,
        "frames": frames,
        "updates": updates,
        "wall": wall,
        "learner_cpu": cpu,
        "worker_cpu": worker_cpu,
        "stages_ms": {k: 1e3 * v / batches for k, v in stages.items()},
    }


def collector_main(args: Any, argv: list[str]) -> None:
    """``--collector KIND ...``: the training loop's frames/s and updates/s per collector kind."""
    torch.set_num_threads(args.threads)
    configure_allocator("auto")  # as train_dqn does (the workers: in their env factory)
    lines = [
        "# Training throughput per collector kind (issue 18), same run",
        "",
        "Command: `python benchmarks/bench_training.py " + " ".join(argv) + "`",
        f"({datetime.date.today()}, torch {torch.__version__}, {os.cpu_count()} CPUs, "
        f"{args.threads} torch thread(s) in the learner and in each worker, precision "
        f"{resolve_precision('auto', 'cpu')}, load average at start: {load_average()}). "
        f"The DQN loop of `train_dqn` (no evaluation / checkpoints) on the `paper_<N>agv` "
        f"preset for {args.loop_batches} timed batches after {args.loop_warmup} untimed ones; "
        "every batch gets the preset's updates, so updates per frame are equal across kinds; "
        f"weights pushed every {args.push_every} batch(es) (`collector.push_every`). "
        "Rates are wall clock (the point of worker processes is parallel cores); CPU: the "
        "learner's process in the timed window / the workers' whole lives incl. start-up "
        "(children, counted at shutdown). x = frames/s over "
        "`single` in the same round with the same learner code; x CPU = `single`'s learner CPU "
        "per batch over this row's (what x would be if the learner is the bottleneck: a "
        "load-robust proxy on a shared machine). learner: `before` = the learner's per-batch "
        "code before issue 18's fourth round (torchrl's `EGreedyModule.step`, `QValueActor` in "
        "the loss, weights extracted at every push), `after` = today's `train_dqn`. The "
        f"learner's CPU ms per batch by stage: {', '.join(STAGES)}. Kinds and learners "
        f"alternate in {args.rounds} rounds.",
        "",
        "| AGVs | round | learner | collector | workers | frames/s | updates/s | "
        "updates per frame | learner CPU s | worker CPU s | x frames/s vs single | "
        "x CPU | learner CPU ms per batch by stage |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for agvs in args.agvs:
        for r in range(args.rounds):
            for learner in args.learner:
                base = base_cpu = None
                for kind in args.collector:
                    cfg = preset(agvs)
                    cfg.threads = args.threads
                    cfg.collector.push_every = args.push_every
                    if kind == "distributed":
                        cfg.collector.launcher = "mp"
                    res = train_loop_rate(
                        cfg, kind, args.loop_batches, args.loop_warmup, args.workers, learner
                    )
                    fps = res["frames"] / res["wall"]
                    cpu = res["learner_cpu"]
                    base = fps if kind == "single" or base is None else base
                    base_cpu = cpu if kind == "single" or base_cpu is None else base_cpu
                    stages = " / ".join(f"{v:.1f}" for v in res["stages_ms"].values())
                    row = (
                        f"| {agvs} | {r + 1} | {learner} | {kind} | {res['workers']} | "
                        f"{fps:,.0f} | {res['updates'] / res['wall']:.1f} | "
                        f"{res['updates'] / max(res['frames'], 1):.4f} | "
                        f"{cpu:.1f} | {res['worker_cpu']:.1f} | {fps / base:.2f} | "
                        f"{base_cpu / cpu:.2f} | {stages} |"
                    )
                    lines.append(row)
                    print(row, flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out_collectors is not None:
        args.out_collectors.parent.mkdir(parents=True, exist_ok=True)
        args.out_collectors.write_text(text)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--agvs", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--collect-batches", type=int, default=15, help="per round and path")
    parser.add_argument("--updates", type=int, default=15, help="per round, path, batch size")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke run)")
    parser.add_argument("--out", type=Path, default=Path("results/bench_training.md"))
    parser.add_argument(
        "--collector",
        nargs="+",
        choices=["single", "multi_sync", "multi_async", "distributed"],
        help="measure the training loop per collector kind instead (issue 18)",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (--collector)")
    parser.add_argument(
        "--learner",
        nargs="+",
        choices=LEARNERS,
        default=["after"],
        help="learner code per batch (--collector): before / after issue 18's fourth round",
    )
    parser.add_argument(
        "--push-every", type=int, default=1, help="collector.push_every (--collector)"
    )
    parser.add_argument("--loop-batches", type=int, default=150, help="timed batches per kind")
    parser.add_argument("--loop-warmup", type=int, default=20, help="untimed batches per kind")
    parser.add_argument(
        "--out-collectors", type=Path, default=None, help="markdown file (--collector)"
    )
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.collector:
        if args.quick:
            args.loop_batches, args.loop_warmup, args.rounds = 4, 2, 1
        collector_main(args, argv)
        return
    if args.quick:
        args.collect_batches, args.updates, args.rounds = 2, 2, 1
        args.batch_sizes, args.agvs = [64], [1]
    torch.set_num_threads(args.threads)
    configure_allocator("auto")  # this process: the memory-format table (today's code)
    fast = resolve_precision("auto", "cpu")
    base = preset(args.agvs[0])
    fpb, upb, bs0 = base.algo.frames_per_batch, base.algo.updates_per_batch, base.algo.batch_size
    lines = [
        "# Training throughput (DQN stack): fp32 path vs fast path, same run",
        "",
        "Command: `python benchmarks/bench_training.py " + " ".join(argv) + "`",
        f"({datetime.date.today()}, torch {torch.__version__}, {os.cpu_count()} CPUs, "
        f"{args.threads} torch thread(s), load average at start: {load_average()}). "
        "before = the training path before issue 15 (fp32, contiguous memory format, for-loop "
        "Adam, a no_grad collection policy, glibc's default malloc); "
        "fp32 = today's code with `precision=fp32` (channels_last, fused Adam, no_grad policy, "
        "`allocator=auto`); "
        f"fast = `precision=auto` (here: **{fast}**: bf16 weights cast per call, oneDNN "
        "conv+ReLU fusion, GEMM head, small-map weight gradients as convolutions) + "
        "`InferencePolicy`, `allocator=auto`. Each path runs in a process of its own (its "
        "malloc settings), one at a time. "
        f"Presets `paper_<N>agv`: {base.env.num_envs} warehouses, {fpb} frames per batch, "
        f"{upb} updates per batch at batch {bs0}. Each cell: wall / CPU time "
        "(the machine is shared: CPU time is what a core of its own would give); "
        "x = fast / fp32 and fast / before (CPU). The paths alternate in "
        f"{args.rounds} rounds.",
        "",
        "| AGVs | path | collection frames/s | "
        + " | ".join(f"updates/s at batch {b}" for b in args.batch_sizes)
        + " | preset training frames/s |",
        "|" + "---|" * (4 + len(args.batch_sizes)),
    ]
    notes = []
    for agvs in args.agvs:
        # each path in its own process (its own malloc settings, ALLOCATOR), one at a time
        procs = {path: PathProcess(agvs, path, args.threads) for path in PATHS}
        for _ in range(args.rounds):
            for proc in procs.values():
                proc.call("collect", args.collect_batches)
            for bs in args.batch_sizes:
                for proc in procs.values():
                    proc.call("updates", bs, args.updates)
        rates, precisions = {}, {}
        for path, proc in procs.items():
            precisions[path], (frames, wall, cpu), updates = proc.call("result")
            col = (frames / wall, frames / cpu)
            ups = {b: (n / w, n / c) for b, (n, w, c) in updates.items()}
            tail = (float("nan"), float("nan"))
            if bs0 in ups:
                tail = tuple(
                    fpb / (fpb / col[i] + upb / ups[bs0][i]) for i in range(2)
                )  # wall, cpu
            rates[path] = (col, ups, tail)
        for path in PATHS:
            col, ups, tail = rates[path]
            label = f"fast ({precisions[path]})" if path == "fast" else path
            row = (
                f"| {agvs} | {label} | {col[0]:,.0f} / {col[1]:,.0f} | "
                + " | ".join(f"{ups[b][0]:.1f} / {ups[b][1]:.1f}" for b in args.batch_sizes)
                + f" | {tail[0]:,.0f} / {tail[1]:,.0f} |"
            )
            lines.append(row)
            print(row, flush=True)
        cf, uf, tf = rates["fast"]
        for ref in ("fp32", "before"):
            c32, u32, t32 = rates[ref]
            ratio = (
                f"| {agvs} | **x fast / {ref}** | **{cf[1] / c32[1]:.2f}** | "
                + " | ".join(f"**{uf[b][1] / u32[b][1]:.2f}**" for b in args.batch_sizes)
                + f" | **{tf[1] / t32[1]:.2f}** |"
            )
            lines.append(ratio)
            print(ratio, flush=True)
        if agvs == args.agvs[0]:
            notes = [
                (path, proc.call("breakdown", bs0, max(4, args.updates)))
                for path, proc in procs.items()
            ]
        for proc in procs.values():
            proc.close()
    lines += [
        "",
        f"## Where an update's time goes (batch {bs0}, {args.agvs[0]} AGV preset, CPU ms per update)",
        "",
        "| stage | " + " | ".join(p for p, _ in notes) + " |",
        "|---|" + "---|" * len(notes),
    ]
    for stage in notes[0][1]:
        lines.append(f"| {stage} | " + " | ".join(f"{d[stage]:.2f}" for _, d in notes) + " |")
    lines.append("| total | " + " | ".join(f"{sum(d.values()):.2f}" for _, d in notes) + " |")
    lines += [
        "",
        f"## Memory format (updates/s at batch {bs0}, CPU, {args.agvs[0]} AGV preset)",
        "",
        "| precision | layout | updates/s (wall / CPU) |",
        "|---|---|---|",
    ]
    for precision, fmt, (n, w, c) in layout_table(preset(args.agvs[0]), args.updates, args.rounds):
        lines.append(f"| {precision} | {fmt} | {n / w:.1f} / {n / c:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
