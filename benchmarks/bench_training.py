"""Training throughput of the DQN stack: collection frames/s, update rate, and the resulting rate.

Builds the objects ``train_dqn`` builds for a preset (``make_env`` with CL, shaping and bool
planes; ``PaperQNet`` in channels_last; ``QValueActor`` + ``EGreedyModule``; torchrl
``Collector``; ``TensorDictPrioritizedReplayBuffer``; ``DQNLoss(double_dqn=True)`` +
``HardUpdate`` + Adam) and times the two halves of the loop separately:

* collection: ``Collector`` batches of ``frames_per_batch`` frames (env step + transforms +
  epsilon-greedy forward + the per-AGV sample flattening), frames/s;
* update: PER sample -> DQNLoss forward (online + target network, Double DQN) -> backward ->
  grad clip -> Adam -> target update -> priority update, updates/s at each batch size.

The training loop's rate follows: with ``u`` updates per ``F``-frame batch,
``frames/s = F / (F / collect_fps + u / updates_per_s)``. Wall clock and process CPU time are
both reported (the machine may be shared: with one thread, CPU time is what a core of its own
would take). Writes ``results/bench_training.md``.

Run: ``python benchmarks/bench_training.py`` (``--quick`` for a smoke run, ``--help``).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from pathlib import Path

import torch
from _common import load_average
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType
from torchrl.modules import EGreedyModule

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.training.dqn import (
    agents_to_samples,
    build_dqn_objective,
    build_qnet,
    build_replay_buffer,
    dqn_update,
    make_qvalue_actor,
)
from sdqn_torchrl.training.env_factory import make_env, observation_channels


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def bench(num_agvs: int, batch_sizes: list[int], collect_batches: int, updates: int) -> dict:
    cfg = TrainConfig()
    cfg.env.num_agvs = num_agvs
    cfg.env.num_actions = 4 if num_agvs == 1 else 5  # as the paper_* presets
    torch.manual_seed(0)
    env = make_env(cfg, cfg.env.num_envs, seed=0)
    net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, (16, 16))
    net.channels_last_()
    actor = make_qvalue_actor(net, cfg.env.num_actions)
    egreedy = EGreedyModule(
        env.full_action_spec_unbatched, eps_init=0.1, eps_end=0.1, action_key=("agents", "action")
    )
    collector = Collector(
        env,
        TensorDictSequential(actor, egreedy),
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
    w0, c0 = _clock()
    frames = 0
    for _ in range(collect_batches):
        batch = next(it)
        frames += batch.numel()
        buffer.extend(agents_to_samples(batch))
    w1, c1 = _clock()
    collector.shutdown()
    result = {
        "agvs": num_agvs,
        "collect_fps": frames / (w1 - w0),
        "collect_fps_cpu": frames / (c1 - c0),
        "updates": {},
    }

    loss_module, target, optimizer = build_dqn_objective(
        cfg.algo, make_qvalue_actor(net, cfg.env.num_actions, multi_agent=False)
    )
    for bs in batch_sizes:

        def update(bs: int = bs) -> None:
            # exactly train_dqn's update step, at batch size bs
            dqn_update(buffer.sample(bs), cfg.algo, net, loss_module, optimizer, target, buffer)

        for _ in range(3):
            update()
        w0, c0 = _clock()
        for _ in range(updates):
            update()
        w1, c1 = _clock()
        result["updates"][bs] = (updates / (w1 - w0), updates / (c1 - c0))
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--agvs", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--collect-batches", type=int, default=60)
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke run)")
    parser.add_argument("--out", type=Path, default=Path("results/bench_training.md"))
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.quick:
        args.collect_batches, args.updates, args.batch_sizes = 5, 5, [64]

    preset = TrainConfig().algo
    lines = [
        "# Training throughput (DQN stack)",
        "",
        "Command: `python benchmarks/bench_training.py " + " ".join(argv or []) + "`",
        f"({datetime.date.today()}, torch {torch.__version__}, {os.cpu_count()} CPUs). "
        f"Preset: {TrainConfig().env.num_envs} warehouses, {preset.frames_per_batch} frames per "
        f"batch, {preset.updates_per_batch} updates per batch at batch {preset.batch_size}. "
        "'wall' is wall clock, 'cpu' the process CPU time (the machine may be shared).",
        "",
    ]
    for threads in args.threads:
        torch.set_num_threads(threads)
        load = load_average()
        lines += [
            f"## torch threads = {threads} (load average at start: {load})",
            "",
            "| AGVs | collection frames/s (wall / cpu) | "
            + " | ".join(f"updates/s at batch {b} (wall / cpu)" for b in args.batch_sizes)
            + " | preset training frames/s (wall / cpu) |",
            "|" + "---|" * (3 + len(args.batch_sizes)),
        ]
        for agvs in args.agvs:
            r = bench(agvs, args.batch_sizes, args.collect_batches, args.updates)
            ups = r["updates"]
            tail = " | - |"
            if preset.batch_size in ups:
                f, u = preset.frames_per_batch, preset.updates_per_batch
                up_wall, up_cpu = ups[preset.batch_size]
                wall = f / (f / r["collect_fps"] + u / up_wall)
                cpu = f / (f / r["collect_fps_cpu"] + u / up_cpu)
                tail = f" | {wall:,.0f} / {cpu:,.0f} |"
            row = (
                f"| {agvs} | {r['collect_fps']:,.0f} / {r['collect_fps_cpu']:,.0f} | "
                + " | ".join(f"{ups[b][0]:.1f} / {ups[b][1]:.1f}" for b in args.batch_sizes)
                + tail
            )
            lines.append(row)
            print(row, flush=True)
        lines.append("")
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
