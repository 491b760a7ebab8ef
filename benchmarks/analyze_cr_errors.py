"""Where the SNN disagrees with the teacher: how many errors the student ANN shares, and how close
the teacher's own call was (its top-2 Q gap) on those states.

Uses the held-out split of a run directory's ``trajectories/`` exactly as ``sdqn-convert`` does
(``_split(data, heldout_fraction, seed)``, the first ``--states`` states).

Run: ``python benchmarks/analyze_cr_errors.py --run <run dir> [--out results/.../cr_errors.md]``
(the run directory holds ``policy.pt`` (teacher), ``student.pt`` and ``trajectories/``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.modules.snn import SpikingQNet
from sdqn_torchrl.training.collect import load_trajectories
from sdqn_torchrl.training.stages import _split


def _load(path: Path) -> PaperQNet:
    payload = torch.load(path, weights_only=True)
    a = payload["architecture"]
    net = PaperQNet(a["in_channels"], a["num_actions"], a["grid_shape"], bias=a["bias"])
    net.load_state_dict(payload["state_dict"])
    return net.eval()


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--states", type=int, default=4000)
    parser.add_argument("--heldout-fraction", type=float, default=0.2)  # cfg.collect
    parser.add_argument("--seed", type=int, default=0)  # cfg.seed
    parser.add_argument("--k", type=float, default=7.0)
    parser.add_argument("--timesteps", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)

    teacher, student = _load(args.run / "policy.pt"), _load(args.run / "student.pt")
    _, heldout = _split(
        load_trajectories(args.run / "trajectories"), args.heldout_fraction, args.seed
    )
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
