"""Soak: long runs with the invariant checks on, and a training run sampling its memory.

Part 1 (``--agent-steps``, default 1e7 per configuration): ``paper`` with 8 AGVs and ``large``
with 32 AGVs, each under (a) uniform random actions straight into the env (physics only),
(b) uniform random actions behind the :class:`~sdqn_torchrl.transforms.SafetyFilter` (plus the
"no stranding" invariant), (c) a planner (``ShortestPathPolicy``, ``PIBTPolicy``: ``--policies shortest_path+filter
pibt+filter``) behind the filter (plus "no stranding").
Every transition is checked with :class:`~sdqn_torchrl.envs.invariants.InvariantChecker`;
finished or truncated jobs reset in place. RSS is sampled as it goes.

Part 2 (``--train-minutes``): ``sdqn-train`` in a subprocess (``threads=1``) for that long,
its RSS sampled every ``--sample-seconds``; then SIGTERM (it checkpoints and exits). The RSS
slope (least squares after a warm-up) is reported in MB per hour.

    python benchmarks/soak.py --agent-steps 1e7 --train-minutes 30 --out results/soak.md
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdqn_torchrl.envs import RMFSEnv  # noqa: E402
from sdqn_torchrl.envs.invariants import INVARIANTS, InvariantChecker  # noqa: E402


def rss_mb(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of ys over xs."""
    n = len(xs)
    if n < 2:
        return float("nan")
    mx, my = sum(xs) / n, sum(ys) / n
    var = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / var if var else float("nan")


class _Random(torch.nn.Module):
    def __init__(self, num_actions: int, seed: int):
        super().__init__()
        self.num_actions = num_actions
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        shape = td.get(("agents", "position")).shape[:-1]
        td.set(("agents", "action"), torch.randint(self.num_actions, shape, generator=self.gen))
        return td


def soak_env(layout: str, num_agvs: int, num_envs: int, policy: str, agent_steps: int, seed=0):
    from torchrl.envs import TransformedEnv

    from sdqn_torchrl.modules.planners import make_planner
    from sdqn_torchrl.transforms import SafetyFilter

    base = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[num_envs], seed=seed, max_steps=2000)
    filtered = policy != "random"
    env = TransformedEnv(base, SafetyFilter()) if filtered else base
    planner = policy.removesuffix("+filter")
    # "<planner>+filter": make_planner's shortest_path | pibt | token_passing behind the filter
    actor = (
        _Random(5, seed) if planner == "random" else make_planner(planner, base.layout, seed=seed)
    )
    checker = InvariantChecker(base.layout, stranding=filtered)
    totals = dict.fromkeys(INVARIANTS, 0)
    steps = agent_steps // (num_envs * num_agvs) + 1
    xs, ys = [], []
    resets = 0
    started = time.perf_counter()
    td = env.reset()
    with torch.no_grad():
        for t in range(steps):
            out, td = env.step_and_maybe_reset(actor(td))
            for key, value in checker.check(out, out["next"]).items():
                totals[key] += value
            resets += int(out["next", "done"].sum())
            if t % max(1, steps // 50) == 0:
                xs.append(t * num_envs * num_agvs / 1e6)
                ys.append(rss_mb())
    seconds = time.perf_counter() - started
    warm = len(xs) // 5
    return {
        "layout": layout,
        "agvs": num_agvs,
        "envs": num_envs,
        "policy": policy,
        "agent_steps": steps * num_envs * num_agvs,
        "jobs_ended": resets,
        "violations": sum(totals.values()),
        "detail": totals,
        "seconds": seconds,
        "rss_start": ys[0],
        "rss_end": ys[-1],
        "rss_slope": slope(xs[warm:], ys[warm:]),
    }


def soak_train(minutes: float, sample_seconds: float, args: list[str], samples_csv=None):
    run_dir = Path(tempfile.mkdtemp(prefix="soak-train-"))
    cmd = [
        sys.executable,
        "-m",
        "sdqn_torchrl.apps.train",
        *args,
        "threads=1",
        "progress=false",
        f"hydra.run.dir={run_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(run_dir / "stderr.log", "w"),  # noqa: SIM115 (lives as long as the run)
    )
    started = time.perf_counter()
    samples = []
    while time.perf_counter() - started < minutes * 60 and proc.poll() is None:
        time.sleep(sample_seconds)
        try:
            samples.append(((time.perf_counter() - started) / 3600, rss_mb(proc.pid)))
        except FileNotFoundError:
            break
    finished_early = proc.poll() is not None
    if not finished_early:
        proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=600)
    warm = [s for s in samples if s[0] * 60 >= min(3.0, minutes / 5)]
    half = samples[len(samples) // 2 :]
    if samples_csv is not None:
        samples_csv.parent.mkdir(parents=True, exist_ok=True)
        samples_csv.write_text("hours,rss_mb\n" + "".join(f"{h:.5f},{m:.1f}\n" for h, m in samples))
    return {
        "command": " ".join(["sdqn-train", *args, "threads=1", "progress=false"]),
        "minutes": (time.perf_counter() - started) / 60,
        "exit": code,
        "finished_early": finished_early,
        "samples": len(samples),
        "rss_first": samples[0][1] if samples else float("nan"),
        "rss_max": max(s[1] for s in samples) if samples else float("nan"),
        "rss_last": samples[-1][1] if samples else float("nan"),
        "rss_slope_mb_per_hour": slope([s[0] for s in warm], [s[1] for s in warm]),
        "rss_slope_second_half": slope([s[0] for s in half], [s[1] for s in half]),
        "eval_rows": max(0, len((run_dir / "eval.csv").read_text().splitlines()) - 1)
        if (run_dir / "eval.csv").exists()
        else 0,
        "run_dir": str(run_dir),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent-steps", type=float, default=1e7)
    parser.add_argument("--train-minutes", type=float, default=30.0)
    parser.add_argument("--sample-seconds", type=float, default=15.0)
    parser.add_argument(
        "--train-args",
        nargs="*",
        default=["experiment=paper_1agv", "logger=none"],
        help="overrides of the training run",
    )
    parser.add_argument("--skip-env", action="store_true")
    parser.add_argument(
        "--configs", nargs="*", default=["paper", "large"], help="layouts of the env soak"
    )
    parser.add_argument(
        "--policies",
        nargs="*",
        default=["random", "random+filter", "shortest_path+filter"],
        help="policies of the env soak, in this order",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    lines = [
        f"Command: `python benchmarks/soak.py {' '.join(sys.argv[1:])}` (torch threads 1; the "
        "machine was shared with other jobs, so seconds are indicative only).",
        "",
    ]
    train = None
    train_proc = None
    if args.train_minutes > 0:
        # the training soak runs alongside the env soak (it is a subprocess); started first
        import threading

        result: dict = {}
        train_proc = threading.Thread(
            target=lambda: result.update(
                soak_train(
                    args.train_minutes,
                    args.sample_seconds,
                    args.train_args,
                    None if args.out is None else args.out.with_suffix(".rss.csv"),
                )
            )
        )
        train_proc.start()
    if not args.skip_env:
        lines += [
            "## Invariants under long runs",
            "",
            "| layout | AGVs | envs | policy | agent-steps | jobs ended | violations | "
            "seconds | RSS start / end (MB) | RSS slope (MB per 1e6 agent-steps) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        configs = {"paper": (8, 256), "large": (32, 64)}
        for layout in args.configs:
            agvs, envs = configs[layout]
            for policy in args.policies:
                r = soak_env(layout, agvs, envs, policy, int(args.agent_steps))
                row = (
                    f"| {layout} | {agvs} | {envs} | {policy} | {r['agent_steps']:,} | "
                    f"{r['jobs_ended']} | {r['violations']} | {r['seconds']:.0f} | "
                    f"{r['rss_start']:.0f} / {r['rss_end']:.0f} | {r['rss_slope']:+.3f} |"
                )
                print(row, flush=True)
                if r["violations"]:
                    print("   ", r["detail"], flush=True)
                lines.append(row)
                if args.out:  # as it goes: a long soak stopped early keeps its rows
                    args.out.parent.mkdir(parents=True, exist_ok=True)
                    args.out.write_text("\n".join(lines) + "\n")
        lines += [
            "",
            f"Invariants checked on every transition: {', '.join(INVARIANTS)} "
            "(stranded: only behind the filter).",
            "",
        ]
    if train_proc is not None:
        train_proc.join()
        train = result
        lines += [
            "## Training run, RSS sampled",
            "",
            f"Command: `{train['command']}`, sampled every {args.sample_seconds:.0f} s, "
            f"stopped by SIGTERM after {train['minutes']:.1f} min (exit status {train['exit']}"
            f"{', finished early' if train['finished_early'] else ''}).",
            "",
            "| samples | RSS first (MB) | RSS max (MB) | RSS last (MB) | "
            "RSS slope after warm-up (MB/hour) | RSS slope, second half (MB/hour) | eval rows |",
            "|---|---|---|---|---|---|---|",
            f"| {train['samples']} | {train['rss_first']:.0f} | {train['rss_max']:.0f} | "
            f"{train['rss_last']:.0f} | {train['rss_slope_mb_per_hour']:+.1f} | "
            f"{train['rss_slope_second_half']:+.1f} | {train['eval_rows']} |",
            "",
        ]
        print("\n".join(lines[-6:]), flush=True)
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
