"""The movement rules of :class:`~sdqn_torchrl.envs.RMFSEnv` as lookup tables and gathers.

Cells are addressed internally by their flat index in the grid padded with one ring of walls
(``(r + 1) * (W + 2) + c + 1``): a move is then ``cell + offset[action]`` and leaving the grid
lands on a wall, so no bounds checks or clamps are needed. :class:`MovementRules` is mixed into
``RMFSEnv``: it builds the tables from ``self.layout`` / ``self._deltas`` and reads the env's
state tensors (``_cell``, ``_loaded``, ``_target_cell``, ``_move_ok``, ``_mask``).
"""

from __future__ import annotations

import torch

from sdqn_torchrl._moves import STAY
from sdqn_torchrl.envs.layout import AISLE, POD, WALL

__all__ = ["MovementRules"]


class MovementRules:
    """The padded-grid tables, the action mask and the executed-move check of ``RMFSEnv``."""

    def _make_lookup_tables(self) -> None:
        """Static tables that turn the movement rules into a few gathers per step.

        Cells are addressed internally by their flat index in the grid padded with one ring of
        walls (``(r + 1) * (W + 2) + c + 1``): a move is then ``cell + offset[action]`` and
        leaving the grid lands on a wall, so no bounds checks or clamps are needed.
        """
        height, width = self.layout.shape
        dev = self.device
        padded = torch.full((height + 2, width + 2), WALL, dtype=torch.int64)
        padded[1:-1, 1:-1] = self.layout.grid
        padded = padded.flatten()
        self._pad_width = width + 2
        self._pad_cells = padded.numel()
        # [2 * cells]: may an unloaded (first half) / loaded (second half) AGV enter the cell when
        # it is not its target; the target itself is always enterable (it is never a wall:
        # targets are pod spots, stations or the AGV's own cell)
        self._passable = torch.cat([(padded == AISLE) | (padded == POD), padded == AISLE]).to(dev)
        self._pad_weights = torch.tensor([self._pad_width, 1], dtype=torch.int64, device=dev)
        self._offsets = (self._deltas * self._pad_weights).sum(-1)
        # stranding: aisle component of every padded cell (K elsewhere) and, per padded target
        # cell, the components it can be reached from loaded (flat [pad_cells * (K + 1)])
        component, reach = self.layout.loaded_reach()
        k = reach.shape[1]
        comp_pad = torch.full((height + 2, width + 2), k - 1, dtype=torch.int64)
        comp_pad[1:-1, 1:-1] = component
        reach_pad = torch.ones(height + 2, width + 2, k, dtype=torch.bool)
        reach_pad[1:-1, 1:-1] = reach.view(height, width, k)
        self._strand_width = k
        self._strand_component = comp_pad.flatten().to(dev)
        self._strand_reach = reach_pad.flatten().to(dev)

    def _padded_cell(self, cells: torch.Tensor) -> torch.Tensor:
        """``[..., 2]`` (row, col) -> ``[...]`` flat index in the wall-padded grid."""
        return (cells * self._pad_weights).sum(-1) + (self._pad_width + 1)

    def _action_mask(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``[n, A, 5]`` mask of the current state; also caches the static part for the step.

        With ``rows``, only those envs changed since the last call (a partial reset): the
        cached mask of the others is still exact and only the rows are recomputed.
        """
        if rows is None:
            self._move_ok, self._mask = self._mask_of(self._cell, self._loaded, self._target_cell)
        else:
            ok, mask = self._mask_of(
                self._cell.index_select(0, rows),
                self._loaded.index_select(0, rows),
                self._target_cell.index_select(0, rows),
            )
            self._move_ok = self._move_ok.index_copy(0, rows, ok)
            self._mask = self._mask.index_copy(0, rows, mask)
        return self._mask

    def _mask_of(self, cell: torch.Tensor, loaded: torch.Tensor, target_cell: torch.Tensor):
        """(static ``ok``, ``action_mask``) ``[k, A, 5]`` for agents in padded ``cell`` ``[k, A]``."""
        k, cells = cell.shape[0], self._pad_cells
        neighbour = cell.unsqueeze(-1) + self._offsets  # [k, A, 5]
        table = neighbour + loaded.unsqueeze(-1) * cells  # loaded AGVs: 2nd half of the table
        ok = self._passable.take(table) | (neighbour == target_cell.unsqueeze(-1))
        occupied = torch.zeros(k, cells, dtype=torch.bool, device=self.device)
        occupied.scatter_(1, cell, True)
        taken = occupied.gather(1, neighbour.flatten(1)).view_as(ok)
        if self.mask_stranding:
            # a loaded AGV's move is refused when the entered cell's aisle component cannot
            # reach its target (non-aisle cells map to an always-True column)
            reach = self._strand_reach.take(
                target_cell.unsqueeze(-1) * self._strand_width
                + self._strand_component.take(neighbour)
            )
            taken = taken | (loaded.unsqueeze(-1) & ~reach)
        mask = ok > taken  # ok and not taken
        mask[..., STAY] = True
        return ok, mask

    def _gather_move_ok(self, action: torch.Tensor) -> torch.Tensor:
        """``_move_ok`` at ``action`` ``[n, A]``; a clear error for actions outside ``0..4``.

        No ``.item()`` on the hot path: on CPU the gather's own bounds check raises (and is
        re-raised with the message below), on other devices ``torch._assert_async`` checks the
        range without waiting for the device. (``_offsets.take`` afterwards would wrap a
        negative action silently, so the check must come first.)
        """
        if action.device.type != "cpu":
            torch._assert_async(
                ((action >= 0) & (action <= STAY)).all(),
                f"('agents', 'action') must be in 0..{STAY} (up, right, down, left, stay)",
            )
        try:
            return self._move_ok.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        except RuntimeError as err:
            raise ValueError(
                f"('agents', 'action') must be in 0..{STAY} (up, right, down, left, stay), got "
                f"values {action.unique().tolist()}"
            ) from err
