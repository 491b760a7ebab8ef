"""Page faults and CPU time of the fast-path DQN update with ``allocator=system`` and ``auto``.

Each setting runs in a process of its own (malloc settings are per process): the
``paper_1agv`` preset's bf16 update at batch 64 (exactly ``bench_training.py``'s fast path),
``--updates`` updates after 5 untimed ones, in ``--rounds`` alternating rounds; user and
system CPU ms and minor page faults per update from ``getrusage``.

Run: ``python benchmarks/bench_allocator.py --out results/throughput/allocator.md``.
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing as mp
import resource
import sys
from pathlib import Path

import torch
from _common import load_average

SETTINGS = ("system", "auto")


def _worker(conn, allocator: str, updates: int) -> None:
    import bench_training as bt

    from sdqn_torchrl.training.allocator import configure_allocator

    torch.set_num_threads(1)
    configure_allocator(allocator)
    s = bt.build(bt.preset(1), "fast")
    s.collector.shutdown()
    for _ in range(5):
        bt._update(s, 64)
    while conn.recv():
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        for _ in range(updates):
            bt._update(s, 64)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        conn.send(
            (r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime, r1.ru_minflt - r0.ru_minflt)
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    ctx = mp.get_context("spawn")
    procs, totals = {}, {a: [0.0, 0.0, 0] for a in SETTINGS}
    for allocator in SETTINGS:
        conn, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, allocator, args.updates))
        proc.start()
        procs[allocator] = (conn, proc)
    for _ in range(args.rounds):
        for allocator, (conn, _) in procs.items():
            conn.send(True)
            for i, v in enumerate(conn.recv()):
                totals[allocator][i] += v
    for conn, proc in procs.values():
        conn.send(False)
        proc.join()
    n = args.updates * args.rounds
    lines = [
        "# The DQN update's memory allocator (issue 15): glibc's defaults against allocator=auto",
        "",
        "Command: `python benchmarks/bench_allocator.py " + " ".join(argv) + "`",
        f"({datetime.date.today()}, torch {torch.__version__}, 1 thread, load average at start: "
        f"{load_average()}). `paper_1agv` preset, bf16 fast path, batch 64, {n} updates per "
        f"setting in {args.rounds} alternating rounds, each setting in its own process.",
        "",
        "| allocator | user CPU ms / update | system CPU ms / update | minor page faults / update | "
        "updates/s (CPU) |",
        "|---|---|---|---|---|",
    ]
    for allocator, (user, system, faults) in totals.items():
        lines.append(
            f"| {allocator} | {1e3 * user / n:.2f} | {1e3 * system / n:.2f} | {faults / n:,.0f} | "
            f"{n / (user + system):.1f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
