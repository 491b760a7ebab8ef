"""Wall-clock time of the README's main job, ``sdqn-pipeline experiment=quickstart``, over seeds.

Each seed runs the real command in a fresh process (its own run directory under ``--workdir``),
timed from start to exit; the table also gives each run's own headline (ANN / SNN completion on
the test jobs, CR, Speck verdict), so a fast run that fails the job does not pass unnoticed.
The machine's CPU model, the flags the precision path depends on and the load average before
each run are printed with the table: the time depends on them.

Usage (from the repository root, on an otherwise idle machine)::

    python benchmarks/quickstart_time.py --seeds 0 1 2 --out results/quickstart.md
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import load_average  # noqa: E402

PRECISION_FLAGS = (
    "avx2",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512dq",
    "avx512_bf16",
    "amx_bf16",
    "avx_ne_convert",
)


def cpu_description() -> tuple[str, str]:
    """``(model name, precision-relevant flags)`` from ``/proc/cpuinfo``."""
    model, flags = "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model == "unknown":
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    present = [f for f in PRECISION_FLAGS if f in flags]
    return f"{model} ({os.cpu_count()} cores)", " ".join(present) or "none of them"


def run_once(seed: int, workdir: Path, extra: list[str]) -> dict:
    run_dir = workdir / f"seed{seed}"
    cmd = [
        "sdqn-pipeline",
        "experiment=quickstart",
        f"seed={seed}",
        f"hydra.run.dir={run_dir}",
        "progress=false",
        *extra,
    ]
    load = load_average()
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout[-3000:] + proc.stderr[-3000:])
        raise SystemExit(f"seed {seed}: {shlex.join(cmd)} exited with {proc.returncode}")
    out = proc.stdout
    stages = dict(re.findall(r"^\[\d/\d\] (\w+): .*\(([^()]*)\)$", out, flags=re.M))
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    cr = re.search(r"Conversion rate .*: ([\d.]+)%", out)
    speck = re.search(r"^Speck: (\w+)", out, flags=re.M)
    summary = json.loads((run_dir / "summary.json").read_text())

    def policy(name: str) -> str:
        row = evaluation[name]
        jobs = int(row["jobs"])
        finished = round(float(row["finished_fraction"]) * jobs)
        return f"{100 * float(row['completion_degree']):.1f}% ({finished}/{jobs})"

    return {
        "seed": seed,
        "wall": wall,
        "load": load,
        "train": stages.get("train", "?"),
        "evaluate": stages.get("evaluate", "?"),
        "bc_updates": summary.get("bc_updates"),
        "ann": policy("ann"),
        "snn": policy("snn"),
        "cr": cr.group(1) if cr else "?",
        "speck": speck.group(1) if speck else "?",
    }


def minutes(seconds: float) -> str:
    return f"{int(seconds // 60)} min {seconds % 60:04.1f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--workdir", type=Path, default=None, help="run directories (default: a temp dir)"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the table there")
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run")
    args = parser.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="quickstart_time_"))
    model, flags = cpu_description()
    rows = []
    for seed in args.seeds:
        row = run_once(seed, workdir, args.overrides)
        print(f"seed {seed}: {minutes(row['wall'])}", flush=True)
        rows.append(row)
    worst = max(r["wall"] for r in rows)
    best = min(r["wall"] for r in rows)
    argv = " ".join(shlex.quote(a) for a in sys.argv[1:])
    lines = [
        "# Quickstart wall-clock time (`sdqn-pipeline experiment=quickstart`)",
        "",
        f"Command: `python benchmarks/quickstart_time.py {argv}` (one fresh process per seed, in an "
        'installed venv; a fresh `pip install -e ".[dev]"` adds its own minutes).',
        "",
        f"CPU: {model}; precision-relevant flags: {flags}; date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "| seed | wall clock | train | evaluate | BC updates | ANN (test jobs) | SNN + filter (test jobs) | CR | Speck | load before |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {minutes(r['wall'])} | {r['train']} | {r['evaluate']} | "
            f"{r['bc_updates']} | {r['ann']} | {r['snn']} | {r['cr']}% | {r['speck']} | {r['load']} |"
        )
    lines += [
        "",
        f"Worst of {len(rows)} seeds: **{minutes(worst)}**; spread {minutes(best)} to {minutes(worst)}.",
        f"Load average after the runs: {load_average()}.",
        "",
    ]
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.write_text(table)


if __name__ == "__main__":
    main()
