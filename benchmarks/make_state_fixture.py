"""Write a small committed fixture of visited states from a run's trajectory dataset.

The SNN latency benchmark times a trained student on states a policy really visits (sparse
one-hot planes with structure), not on random planes. The fixture holds the first ``--n``
held-out states of the dataset's by-episode split, bit-packed (512 states of 6x16x16 planes are
about 100 kB).

Run: ``python benchmarks/make_state_fixture.py --run runs/protocol_1agv --n 512
--out benchmarks/fixtures/snn_1agv_states.pt`` (the run directory holds ``trajectories/``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

__all__ = ["load_state_fixture", "save_state_fixture"]


def save_state_fixture(states: torch.Tensor, path: Path, meta: dict) -> None:
    """Bit-pack bool states ``[N, C, H, W]`` into ``path`` with ``meta``."""
    bits = np.packbits(states.bool().numpy().reshape(len(states), -1), axis=1)
    torch.save({"packed": torch.from_numpy(bits), "shape": list(states.shape), "meta": meta}, path)


def load_state_fixture(path: Path) -> tuple[torch.Tensor, dict]:
    """``(states bool [N, C, H, W], meta)`` of a fixture written by :func:`save_state_fixture`."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    shape = payload["shape"]
    flat = np.unpackbits(payload["packed"].numpy(), axis=1)[:, : int(np.prod(shape[1:]))]
    return torch.from_numpy(flat.astype(bool)).reshape(shape), payload["meta"]


def main() -> None:
    from sdqn_torchrl.training.collect import load_trajectories

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="run dir with trajectories/")
    parser.add_argument("--n", type=int, default=512)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "fixtures" / "snn_1agv_states.pt"
    )
    args = parser.parse_args()
    data = load_trajectories(args.run / "trajectories")
    meta = json.loads((args.run / "trajectories" / "dataset.json").read_text())
    held = data[torch.as_tensor(data["split"]) == 1]
    states = torch.as_tensor(held["observation"][: args.n])
    info = {
        "description": (
            f"held-out states (by-episode split) of a {meta['num_agvs']}-AGV collection on "
            f"'{meta['layout']}', collect.seed={meta['seed']}, epsilon {meta['epsilon']}"
        ),
        "dataset": {k: v for k, v in meta.items() if k != "split"},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_state_fixture(states, args.out, info)
    print(f"wrote {len(states)} states {tuple(states.shape[1:])} to {args.out}")


if __name__ == "__main__":
    main()
