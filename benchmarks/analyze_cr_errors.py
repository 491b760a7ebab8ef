"""Where the SNN disagrees with the teacher: how many errors the student ANN shares, and how close
the teacher's own call was (its top-2 Q gap) on those states.

Loads the networks and the held-out split of a run directory exactly as ``sdqn-convert`` does
(``load_qnet``, ``load_dataset_split`` under the experiment's config and overrides), the first
``--states`` held-out states.

Run: ``python benchmarks/analyze_cr_errors.py --run <run dir> [--out results/.../cr_errors.md]
[--experiment guided_1agv] [--override collect.num_states=100000 ...]`` (the run directory
holds ``policy.pt`` (teacher), ``student.pt`` and ``trajectories/``; without overrides the
collection settings are read from its ``dataset.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from sdqn_torchrl.apps._hydra import CONFIG_PATH
from sdqn_torchrl.snn import SpikingQNet
from sdqn_torchrl.training.policy_files import load_qnet
from sdqn_torchrl.training.stages import load_dataset_split


def _config(run: Path, experiment: str, overrides: list[str]):
    """The experiment's config; the collection settings default to the run's dataset.json."""
    meta = json.loads((run / "trajectories" / "dataset.json").read_text())
    defaults = [f"collect.{key}={meta[key]}" for key in ("num_states", "seed", "epsilon")]
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose("config", [f"experiment={experiment}", *defaults, *overrides])


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--states", type=int, default=4000)
    parser.add_argument("--experiment", default="guided_1agv", help="the run's experiment preset")
    parser.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the run")
    parser.add_argument("--k", type=float, default=7.0)
    parser.add_argument("--timesteps", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    cfg = _config(args.run, args.experiment, args.override)
    teacher, student = (
        load_qnet(cfg, args.run / "policy.pt"),
        load_qnet(cfg, args.run / "student.pt"),
    )
    _, heldout = load_dataset_split(cfg, args.run)
    x = heldout["observation"][: args.states].float()
    snn = SpikingQNet.from_ann(student, timesteps=args.timesteps, first_layer_scale=args.k)
    with torch.no_grad():
        q, s, o = teacher(x), student(x), snn(x)
    label = q.argmax(-1)
    wrong = o.argmax(-1) != label
    ann_wrong = s.argmax(-1) != label
    top2 = q.topk(2, -1).values
    gap = top2[:, 0] - top2[:, 1]
    ordered = o.sort(-1, descending=True).values
    tie = ordered[:, 0] == ordered[:, 1]
    rows = [
        ("held-out states", f"{len(x)}"),
        ("CR (SNN vs teacher)", f"{1 - wrong.float().mean().item():.4%}"),
        ("student ANN vs teacher", f"{1 - ann_wrong.float().mean().item():.4%}"),
        ("SNN disagreements", f"{int(wrong.sum())}"),
        ("... where the student ANN disagrees too", f"{int((wrong & ann_wrong).sum())}"),
        ("... where the SNN's top two spike counts tie", f"{int((wrong & tie).sum())}"),
        ("teacher top-2 Q gap, median over all states", f"{gap.median().item():.3f}"),
        (
            "teacher top-2 Q gap, median over the disagreements",
            f"{gap[wrong].median().item():.3f}" if wrong.any() else "-",
        ),
    ]
    text = (
        f"`python benchmarks/analyze_cr_errors.py --run <run> --states {args.states}` "
        f"(k={args.k:g}, T={args.timesteps}, multi-spike)\n\n| quantity | value |\n|---|---|\n"
        + "".join(f"| {a} | {b} |\n" for a, b in rows)
    )
    print(text)
    if args.out is not None:
        args.out.write_text(text)
    return text


if __name__ == "__main__":
    main()
