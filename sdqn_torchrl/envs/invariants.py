"""The simulator's physical invariants, checked on one batched transition (vectorised).

Used by the layout-fuzzing tests and the soak benchmark (``benchmarks/soak.py``); useful when
changing :class:`~sdqn_torchrl.envs.RMFSEnv`. Every check counts violating agent-steps over the
whole batch with tensor operations (no loop over environments or agents).

>>> import torch
>>> from sdqn_torchrl.envs import RMFSEnv
>>> env = RMFSEnv("paper", num_agvs=8, batch_size=[4], seed=0)
>>> checker = InvariantChecker(env.layout)
>>> td = env.reset()
>>> td["agents", "action"] = torch.randint(5, (4, 8))
>>> out = env.step(td)
>>> sum(checker.check(out, out["next"]).values())
0
"""

from __future__ import annotations

from tensordict import TensorDictBase

from sdqn_torchrl.envs.layout import POD, STATION, WarehouseLayout

__all__ = ["InvariantChecker", "INVARIANTS"]

#: the names :meth:`InvariantChecker.check` reports
INVARIANTS = (
    "out_of_bounds",
    "shared_cell",
    "swap",
    "jump",
    "on_wall",
    "loaded_foreign_pod_spot",
    "station_not_target",
    "pods_not_conserved",
    "stranded",
)


class InvariantChecker:
    """Count violations of the RMFS rules in a transition ``(td, td["next"])``.

    Args:
        layout: the warehouse.
        stranding: also count loaded AGVs on an aisle cell from which their target is
            unreachable (``"stranded"``); holds only with the stranding mask and an action
            check (:class:`~sdqn_torchrl.transforms.SafetyFilter`) in front of the env.
    """

    def __init__(self, layout: WarehouseLayout, stranding: bool = False) -> None:
        self.layout = layout
        self.stranding = stranding
        self.height, self.width = layout.shape
        self.pod_spot = (layout.grid == POD).flatten()
        self.station = (layout.grid == STATION).flatten()
        self.wall = (layout.grid == 3).flatten()
        self.num_pods = layout.num_pods
        if stranding:
            component, reach = layout.loaded_reach()
            self.component = component.flatten()
            self.reach = reach

    def check(self, td: TensorDictBase, nxt: TensorDictBase) -> dict[str, int]:
        """Violating agent-steps (or env-steps, for pod conservation) per invariant."""
        prev = td.get(("agents", "position"))
        pos = nxt.get(("agents", "position"))
        h, w = self.height, self.width
        a = pos.shape[-2]
        out: dict[str, int] = {}
        inside = (pos[..., 0] >= 0) & (pos[..., 0] < h) & (pos[..., 1] >= 0) & (pos[..., 1] < w)
        out["out_of_bounds"] = int((~inside).sum())
        cell = (pos[..., 0].clamp(0, h - 1) * w + pos[..., 1].clamp(0, w - 1)).reshape(-1, a)
        ordered = cell.sort(-1).values
        out["shared_cell"] = int((ordered[:, 1:] == ordered[:, :-1]).sum())
        moved = (pos != prev).any(-1)
        if a > 1:
            swap = (pos.unsqueeze(-2) == prev.unsqueeze(-3)).all(-1) & (
                prev.unsqueeze(-2) == pos.unsqueeze(-3)
            ).all(-1)
            swap &= moved.unsqueeze(-1) & moved.unsqueeze(-2)
            out["swap"] = int(swap.sum()) // 2
        else:
            out["swap"] = 0
        out["jump"] = int(((pos - prev).abs().sum(-1) > 1).sum())
        flat = cell.reshape(pos.shape[:-1])
        out["on_wall"] = int(self.wall[flat].sum())
        loaded = nxt.get(("agents", "loaded")).squeeze(-1)
        target = nxt.get(("agents", "target"))
        # on arrival the target moves on (pod lifted / delivered), hence the goal_reached
        # exemption: an AGV may only *enter* a pod spot loaded, or a station, as its target
        arrived = nxt.get(("agents", "goal_reached")).squeeze(-1)
        at_target = (pos == target).all(-1)
        entered = moved & ~at_target & ~arrived
        out["loaded_foreign_pod_spot"] = int((loaded & self.pod_spot[flat] & entered).sum())
        out["station_not_target"] = int((self.station[flat] & entered).sum())
        pods = nxt.get("pod_map").sum((-1, -2)) + loaded.sum(-1)
        out["pods_not_conserved"] = int((pods != self.num_pods).sum())
        if self.stranding:
            tcell = target[..., 0] * w + target[..., 1]
            ok = self.reach[tcell, self.component[flat]]
            out["stranded"] = int((loaded & ~ok).sum())
        else:
            out["stranded"] = 0
        return out
