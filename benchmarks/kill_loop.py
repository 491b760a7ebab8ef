"""Run the hard-kill test many times in a row: ``kill -9`` of ``sdqn-train``, then resume.

Each round kills a DQN run and a behaviour-cloning run, either inside a checkpoint save (a
random save number, via the ``SDQN_FAULT_KILL_IN_SAVE`` hook) or after a random delay, resumes
it and checks ``eval.csv`` against an uninterrupted run (no duplicated or missing rows), the
learning curve, the final policy and that no temporaries are left behind.

    python benchmarks/kill_loop.py --rounds 10 --out results/kill_loop.md   # 20 kill-resume runs
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.apps.test_hard_kill import kill_and_resume, reference_frames  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="kill-loop-"))
    expected, seconds = {}, {}
    for s in ("dqn", "bc"):
        started = time.perf_counter()
        expected[s] = reference_frames(s, work / s)
        seconds[s] = time.perf_counter() - started
    print(f"uninterrupted runs: {seconds} s; eval rows at frames {expected}", flush=True)
    lines = [
        f"Command: `python benchmarks/kill_loop.py {' '.join(sys.argv[1:])}`; uninterrupted "
        f"runs took {seconds['dqn']:.0f} s (DQN) and {seconds['bc']:.0f} s (BC) here.",
        "",
        "| round | scenario | kill | outcome | seconds |",
        "|---|---|---|---|---|",
    ]
    passed = 0
    for r in range(args.rounds):
        for scenario in ("dqn", "bc"):
            in_save = rng.random() < 0.5
            started = time.perf_counter()
            try:
                how = kill_and_resume(
                    scenario,
                    work / scenario,
                    expected[scenario],
                    kill_in_save=rng.randint(1, 3) if in_save else None,
                    # a random moment in the second half of an uninterrupted run's duration
                    # (the first half is mostly interpreter start-up and imports)
                    delay=0.0 if in_save else rng.uniform(0.5, 1.0) * seconds[scenario],
                )
                outcome = "pass"
                passed += 1
            except AssertionError as err:
                how, outcome = "see message", f"FAIL: {str(err)[:300]}"
            row = f"| {r} | {scenario} | {how} | {outcome} | {time.perf_counter() - started:.0f} |"
            print(row, flush=True)
            lines.append(row)
            if args.out:  # as it goes: a long loop stopped early keeps its rows
                args.out.write_text("\n".join(lines) + "\n")
    total = 2 * args.rounds
    lines.append(f"\n{passed}/{total} kill-and-resume runs passed ({args.rounds} rounds in a row).")
    print(lines[-1])
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    sys.exit(0 if passed == total else 1)


if __name__ == "__main__":
    main()
