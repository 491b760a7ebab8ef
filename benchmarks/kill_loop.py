"""Run the hard-kill test many times in a row: ``kill -9`` of ``sdqn-train``, then resume.

Each round kills a DQN run and a behaviour-cloning run, either inside a checkpoint save (a
random save number, via the ``SDQN_FAULT_KILL_IN_SAVE`` hook) or after a random delay (a run
that finishes before it is tried again with an earlier kill), resumes it and checks ``eval.csv``
and the csv logger's scalars against an uninterrupted run (no duplicated or missing rows), the
learning curve, the final policy and that no temporaries are left behind. Stops at the first
failure.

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
    passed = killed = in_saves = 0
    for r in range(args.rounds):
        for scenario in ("dqn", "bc"):
            in_save = rng.random() < 0.5
            # a random moment of an uninterrupted run's duration, after the first third
            # (mostly interpreter start-up and imports)
            high = 0.95
            started = time.perf_counter()
            for _attempt in range(4):  # a run that finished before the kill is tried again
                try:
                    how = kill_and_resume(
                        scenario,
                        work / scenario,
                        expected[scenario],
                        kill_in_save=rng.randint(1, 3) if in_save else None,
                        delay=0.0 if in_save else rng.uniform(0.3, high) * seconds[scenario],
                    )
                    outcome = "pass"
                except AssertionError as err:
                    how, outcome = "see message", f"FAIL: {str(err)[:300]}"
                if not how.startswith("finished before the kill"):
                    break
                high = 0.6  # the machine got faster than the measured run: kill earlier
            passed += outcome == "pass"
            killed += how.startswith("killed")
            in_saves += how.startswith("killed inside")
            row = f"| {r} | {scenario} | {how} | {outcome} | {time.perf_counter() - started:.0f} |"
            print(row, flush=True)
            lines.append(row)
            if args.out:  # as it goes: a long loop stopped early keeps its rows
                args.out.write_text("\n".join(lines) + "\n")
            if outcome != "pass":
                break
        if outcome != "pass":
            break
    total = 2 * args.rounds
    lines.append(
        f"\n{passed}/{total} kill-and-resume runs passed in a row ({args.rounds} rounds; "
        f"{killed} SIGKILLed: {in_saves} inside a checkpoint save, {killed - in_saves} at a "
        f"random moment; the others finished before the kill)."
    )
    print(lines[-1])
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    sys.exit(0 if passed == total else 1)


if __name__ == "__main__":
    main()
