"""Warehouse layouts: parsing, validation, shipped maps and shortest-path distance fields."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import torch

from sdqn_torchrl.envs._grid_graph import (
    UNREACHABLE,
    component_labels,
    component_reach,
    distance_fields_of,
    flood,
    neighbour_labels,
)

__all__ = ["WarehouseLayout", "LayoutError", "AISLE", "POD", "STATION", "WALL", "LEGEND"]

AISLE, POD, STATION, WALL = 0, 1, 2, 3
#: Map characters. ``@`` is an aisle cell that is also an AGV start cell (AGV ``i`` starts on the
#: ``i``-th ``@`` in reading order). Blank lines are skipped. Comment lines come before the
#: map: they start with ``#`` followed by a space and hold some character that is no map
#: character (a word); any other line is a grid row, so a wall followed by a mistyped space
#: (``# P.P.#``) is an error naming the cell, never a row silently dropped as a comment.
LEGEND = {".": AISLE, "@": AISLE, "P": POD, "S": STATION, "#": WALL}
_CELL_NAMES = {AISLE: "aisle", POD: "pod storage spot", STATION: "picking station", WALL: "wall"}


def _is_comment(line: str) -> bool:
    """A header comment: ``# `` and some character that is no map character (not a grid row)."""
    return line.startswith("# ") and bool(set(line) - set(LEGEND) - {" "})


class LayoutError(ValueError):
    """A warehouse map that cannot be used; the message names the cell or row and the fix."""


@dataclass(frozen=True, eq=False)
class WarehouseLayout:
    """A Kiva-style warehouse grid: aisles, pod storage spots, picking stations, walls, AGV starts.

    Build one from text (one character per cell, see :data:`LEGEND`), from a file, or by name
    (``"paper"``, ``"large"``: maps shipped in ``sdqn_torchrl/envs/layouts``).

    Movement rules encoded by :meth:`passable` (and used by :class:`~sdqn_torchrl.envs.RMFSEnv`):
    walls never; an unloaded AGV may use aisles and drive under pod spots; a loaded AGV may use
    aisles and only its own target spot/station; a picking station only when it is the target.

    Examples:
        >>> layout = WarehouseLayout.paper()
        >>> layout.shape, layout.num_pods, layout.num_stations
        ((16, 16), 100, 4)
        >>> tiny = WarehouseLayout.from_ascii('''
        ... @..S
        ... .PP.
        ... ....
        ... ''')
        >>> tiny.num_pods, tiny.start_cells
        (2, ((0, 0),))
    """

    grid: torch.Tensor  # int64 [H, W] of AISLE/POD/STATION/WALL
    start_cells: tuple[tuple[int, int], ...] = ()
    name: str = "custom"
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_ascii(cls, text: str, name: str = "custom", validate: bool = True) -> WarehouseLayout:
        """Parse a map (see :data:`LEGEND`); raises :class:`LayoutError` naming the bad row/cell."""
        numbered: list[tuple[int, str]] = []
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.strip()
            if not line:
                continue
            if not numbered and _is_comment(line):
                continue
            numbered.append((number, line))
        if not numbered:
            raise LayoutError(f"layout {name!r} is empty: give one line of cells per grid row")
        rows = [row for _, row in numbered]
        # the most common row length (the first row's on a tie), so that the odd row is named
        lengths = [len(row) for row in rows]
        width = max(dict.fromkeys(lengths), key=lengths.count)
        cells, starts = [], []
        for r, (number, row) in enumerate(numbered):
            # grid rows skip comments and blank lines: name the text line too when it differs
            where = f"row {r}" + (f" (line {number})" if number != r + 1 else "")
            if len(row) != width:
                raise LayoutError(
                    f"layout {name!r} is not rectangular: {where} has {len(row)} cells, the other "
                    f"rows have {width}; every row must have the same number of characters "
                    "(spaces at the start or end of a line are ignored)"
                )
            codes = []
            for c, ch in enumerate(row):
                if ch not in LEGEND:
                    raise LayoutError(
                        f"layout {name!r}: unknown character {ch!r} at {where}, column {c}; "
                        f"allowed: {', '.join(repr(k) for k in LEGEND)} (legend: . aisle, @ AGV "
                        f"start, P pod spot, S picking station, # wall)"
                        + ("; comment lines ('# ' and text) go before the map" if ch == " " else "")
                    )
                codes.append(LEGEND[ch])
                if ch == "@":
                    starts.append((r, c))
            cells.append(codes)
        layout = cls(torch.tensor(cells, dtype=torch.int64), tuple(starts), name)
        if validate:
            layout.validate()
        return layout

    @classmethod
    def from_file(cls, path: str | Path, validate: bool = True) -> WarehouseLayout:
        """Read a map file (see :meth:`from_ascii`)."""
        path = Path(path)
        if not path.is_file():
            raise LayoutError(f"layout file {str(path)!r} does not exist")
        return cls.from_ascii(path.read_text(), name=path.stem, validate=validate)

    @classmethod
    def available(cls) -> list[str]:
        """Names of the shipped layouts."""
        folder = resources.files("sdqn_torchrl.envs") / "layouts"
        return sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".txt"))

    @classmethod
    def named(cls, name: str) -> WarehouseLayout:
        """A shipped layout by name (see :meth:`available`)."""
        return _named_layout(name)

    @classmethod
    def paper(cls) -> WarehouseLayout:
        """The paper's 16x16 warehouse: 100 pods, 4 picking stations, 8 AGV start cells."""
        return cls.named("paper")

    @classmethod
    def grid(
        cls,
        block_rows: int,
        block_cols: int,
        block_shape: tuple[int, int] = (2, 2),
        aisle_width: int = 1,
        stations: int | Sequence[tuple[int, int]] | None = None,
        start_cells: int | Sequence[tuple[int, int]] = 8,
        name: str | None = None,
    ) -> WarehouseLayout:
        """A parametric Kiva-style map: blocks of pod spots separated by aisles, stations below.

        The map is ``block_rows x block_cols`` blocks of ``block_shape`` pod spots with
        ``aisle_width``-cell aisles between and around them (so ``H = block_rows * (bh + w) + w``,
        likewise ``W``). Picking stations replace cells of the bottom aisle row where the column
        aisles end, as in the paper's map; AGV start cells lie on the horizontal aisles above
        pod columns, top aisle first. ``WarehouseLayout.grid(5, 5)`` is the shipped ``paper``
        map. The result is validated (:meth:`validate`, with ``station_assignment="random"``: every
        pod spot has a loaded round trip to every station); :meth:`to_ascii` gives its text.

        Args:
            block_rows / block_cols: number of pod blocks down / across.
            block_shape: ``(rows, cols)`` pod spots per block. A block more than two spots wide
                in both directions has inner spots with no aisle neighbour, which loaded AGVs
                cannot leave: validation rejects it.
            aisle_width: cells per aisle (1 is the paper's one-lane aisles).
            stations: ``None`` (one station at the bottom end of every interior column aisle),
                a number (spread evenly over those ends), or explicit ``(row, col)`` aisle cells.
            start_cells: a number of AGV start cells, or explicit ``(row, col)`` aisle cells
                (AGV ``i`` takes the ``i``-th in reading order, as with ``@`` in a text map).
            name: the layout's name (default ``grid_<rows>x<cols>``).

        Examples:
            >>> layout = WarehouseLayout.grid(5, 5)
            >>> layout.shape, layout.num_pods, layout.num_stations, len(layout.start_cells)
            ((16, 16), 100, 4, 8)
            >>> torch.equal(layout.grid, WarehouseLayout.paper().grid)
            True
            >>> big = WarehouseLayout.grid(21, 21, stations=12, start_cells=128)
            >>> big.shape, big.num_pods, len(big.start_cells)
            ((64, 64), 1764, 128)
        """
        # the generator builds cells with this module's constants: imported here, not at the top
        from sdqn_torchrl.envs._layout_generator import block_grid

        cells, start, name = block_grid(
            block_rows, block_cols, block_shape, aisle_width, stations, start_cells, name
        )
        # validated for RMFSEnv's default random station assignment: explicit station cells can
        # cut pods off from some stations, which would leave random jobs unfinishable
        return cls(cells, tuple(start), name).validate(station_assignment="random")

    @classmethod
    def random_grid(cls, seed: int, min_size: int = 16, max_size: int = 64) -> WarehouseLayout:
        """A random :meth:`grid` map with both sides in ``[min_size, max_size]``.

        Draws the block shape (any shape whose spots all have an aisle neighbour), the aisle
        width (1, or 2 one time in four), the block counts, the number of stations and uses
        every start position (an aisle cell above each pod column), from ``seed`` alone: the
        same seed gives the same map. Property tests and benchmarks of the planners use it.

        Examples:
            >>> layout = WarehouseLayout.random_grid(3, 16, 32)
            >>> all(16 <= side <= 32 for side in layout.shape)
            True
            >>> torch.equal(layout.grid, WarehouseLayout.random_grid(3, 16, 32).grid)
            True
        """
        from sdqn_torchrl.envs._layout_generator import random_grid_args

        return cls.grid(**random_grid_args(seed, min_size, max_size))

    @classmethod
    def load(cls, spec: str | Path | WarehouseLayout) -> WarehouseLayout:
        """A layout from a name, a path to a map file, or a layout (returned as is)."""
        if isinstance(spec, WarehouseLayout):
            return spec
        spec_str = str(spec)
        if spec_str in cls.available():
            return cls.named(spec_str)
        if Path(spec_str).is_file():
            return cls.from_file(spec_str)
        raise LayoutError(
            f"unknown layout {spec_str!r}: use a shipped name ({', '.join(cls.available())}) or "
            f"the path of a map file"
        )

    # ------------------------------------------------------------------ properties
    @property
    def shape(self) -> tuple[int, int]:
        return int(self.grid.shape[0]), int(self.grid.shape[1])

    @property
    def num_cells(self) -> int:
        return self.grid.numel()

    def cells_of(self, kind: int) -> torch.Tensor:
        """``[K, 2]`` int64 (row, col) of every cell of ``kind``, in reading order."""
        return (self.grid == kind).nonzero()

    @property
    def pod_cells(self) -> torch.Tensor:
        return self._cached("pods", lambda: self.cells_of(POD))

    @property
    def station_cells(self) -> torch.Tensor:
        return self._cached("stations", lambda: self.cells_of(STATION))

    @property
    def num_pods(self) -> int:
        return int(self.pod_cells.shape[0])

    @property
    def num_stations(self) -> int:
        return int(self.station_cells.shape[0])

    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def to_ascii(self) -> str:
        chars = {AISLE: ".", POD: "P", STATION: "S", WALL: "#"}
        rows = [[chars[int(v)] for v in row] for row in self.grid]
        for r, c in self.start_cells:
            rows[r][c] = "@"
        return "\n".join("".join(row) for row in rows) + "\n"

    # ------------------------------------------------------------------ movement rules
    def passable(self, loaded: bool) -> torch.Tensor:
        """``[H, W]`` bool: cells an AGV may enter when they are *not* its target."""
        if loaded:
            return self.grid == AISLE
        return (self.grid == AISLE) | (self.grid == POD)

    def distance_fields(self, loaded: bool) -> torch.Tensor:
        """Shortest-path lengths under the movement rules, for every target cell.

        Returns:
            ``[H*W, H, W]`` int64: entry ``[t, r, c]`` is the number of moves from cell ``(r, c)``
            to target cell ``t = row * W + col``, where every entered cell must be passable for
            the load state or be the target itself. The start cell need not be passable (a
            loaded AGV leaving the pod spot it just picked up from). Unreachable: ``2**30``.
        """
        return self._cached(("dist", bool(loaded)), lambda: self._compute_distances(loaded))

    def _compute_distances(self, loaded: bool) -> torch.Tensor:
        return distance_fields_of(self.passable(loaded))

    def loaded_reach(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Which targets a loaded AGV can still reach, as a compact layout-derived table.

        A loaded AGV only enters aisle cells and its own target, so from an aisle cell it can
        reach target ``t`` iff its aisle component touches ``t`` (contains it or a neighbour of
        it). Equivalent to ``distance_fields(loaded=True)[t, r, c] < 2**30`` for aisle cells, in
        ``O(cells x components)`` memory instead of ``O(cells**2)``.

        Returns:
            ``(component, reach)``: ``component`` int64 ``[H, W]``, the aisle component of each
            aisle cell (``0..K-1``) and ``K`` for every other cell; ``reach`` bool
            ``[H*W, K + 1]``, ``reach[t, k]``: target cell ``t = row * W + col`` is reachable
            from component ``k`` (column ``K`` is all True: non-aisle cells are only entered
            when they are the target).

        Examples:
            >>> layout = WarehouseLayout.paper()
            >>> component, reach = layout.loaded_reach()
            >>> station = 15 * 16 + 3
            >>> bool(reach[station, component[15, 10]])  # a pocket closed by stations
            False
            >>> bool(reach[station, component[15, 4]])  # the pocket next to this station
            True
        """
        return self._cached("loaded_reach", self._compute_loaded_reach)

    def _compute_loaded_reach(self) -> tuple[torch.Tensor, torch.Tensor]:
        return component_reach(self.grid == AISLE)

    def distance(self, source: tuple[int, int], target: tuple[int, int], loaded: bool) -> int:
        """Moves from ``source`` to ``target`` (``2**30`` if unreachable)."""
        width = self.shape[1]
        return int(
            self.distance_fields(loaded)[target[0] * width + target[1], source[0], source[1]]
        )

    # ------------------------------------------------------------------ validation
    def validate(
        self, num_agvs: int | None = None, station_assignment: str | None = None
    ) -> WarehouseLayout:
        """Check the layout can host the job; raise :class:`LayoutError` naming the problem.

        Checks: at least one pod spot and one picking station; every pod spot reachable by an
        unloaded AGV from every start cell (or any aisle if there are no start cells), and by a
        loaded AGV from the spot to some station and back; every station reachable loaded from
        some pod spot; at least ``num_agvs`` start cells. With ``station_assignment="random"``
        (:class:`~sdqn_torchrl.envs.RMFSEnv`'s default: a task's station is drawn uniformly)
        every pod spot needs a loaded round trip to *every* station, or some jobs could never
        be finished; ``"nearest"`` only needs one per pod spot (the nearest reachable one is
        assigned).

        Args:
            num_agvs: AGVs that need a start cell each (``None``: not checked).
            station_assignment: ``"random"``, ``"nearest"`` or ``None`` (one station per pod).

        Examples:
            >>> split = WarehouseLayout.from_ascii('''
            ... @..P..
            ... S.PP.S
            ... ''', validate=False)
            >>> _ = split.validate(station_assignment="nearest")
            >>> split.validate(station_assignment="random")  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            sdqn_torchrl.envs.layout.LayoutError: ... pod spot (1, 2) has no loaded route to picking station (1, 5) ...
        """
        if station_assignment not in (None, "random", "nearest"):
            raise LayoutError(
                f"station_assignment must be 'random' or 'nearest', got {station_assignment!r}"
            )
        height, width = self.shape
        if self.num_pods == 0:
            raise LayoutError(
                f"layout {self.name!r} has no pod storage spot ('P'): add at least one"
            )
        if self.num_stations == 0:
            raise LayoutError(
                f"layout {self.name!r} has no picking station ('S'): add at least one"
            )
        if not bool((self.grid == AISLE).any()):
            raise LayoutError(
                f"layout {self.name!r} has no aisle cell ('.' or '@'): AGVs drive on aisles, "
                f"add some next to the pod spots and stations"
            )
        for r, c in self.start_cells:
            if int(self.grid[r, c]) != AISLE:
                raise LayoutError(f"layout {self.name!r}: start cell ({r}, {c}) is not an aisle")
        if num_agvs is not None:
            if num_agvs < 1:
                raise LayoutError(f"num_agvs must be at least 1, got {num_agvs}")
            if num_agvs > len(self.start_cells):
                raise LayoutError(
                    f"layout {self.name!r} has {len(self.start_cells)} AGV start cells ('@') but "
                    f"{num_agvs} AGVs were requested: mark more aisle cells with '@' or use fewer AGVs"
                )
        # Flood fills, not all-pairs distances: validation must stay cheap on large maps.
        sources = list(self.start_cells) or [tuple(self.cells_of(AISLE)[0].tolist())]
        unloaded_reach = flood(self.passable(loaded=False), sources[0])
        aisle_label = component_labels(self.grid == AISLE)
        pods, stations = self.pod_cells, self.station_cells
        pod_labels = neighbour_labels(aisle_label, pods)  # [P, 4]
        station_labels = neighbour_labels(aisle_label, stations)  # [S, 4]
        shared = (
            (
                (pod_labels[:, None, :, None] == station_labels[None, :, None, :])
                & (pod_labels[:, None, :, None] < UNREACHABLE)
            )
            .any(-1)
            .any(-1)
        )  # [P, S]: a loaded route pod -> station (and back: the graph is undirected)
        adjacent = (pods[:, None, :] - stations[None, :, :]).abs().sum(-1) == 1
        round_trip = shared | adjacent
        for r, c in sources[1:]:
            if not bool(unloaded_reach[r, c]):
                raise LayoutError(
                    f"layout {self.name!r}: start cell ({r}, {c}) is cut off from start cell "
                    f"{sources[0]} (walls or stations between them): an AGV starting there can "
                    f"never reach the pods of the other; connect the two by an aisle"
                )
        for p in range(self.num_pods):
            r, c = pods[p].tolist()
            if not bool(unloaded_reach[r, c]):
                raise LayoutError(
                    f"layout {self.name!r}: pod spot ({r}, {c}) is unreachable for an unloaded AGV "
                    f"from start cell {sources[0]}; connect it to an aisle"
                )
            if not bool(round_trip[p].any()):
                raise LayoutError(
                    f"layout {self.name!r}: pod spot ({r}, {c}) has no loaded route to a picking "
                    f"station and back (loaded AGVs may only use aisles); give it an aisle neighbour"
                )
        for s in range(self.num_stations):
            if not bool(round_trip[:, s].any()):
                r, c = stations[s].tolist()
                raise LayoutError(
                    f"layout {self.name!r}: picking station ({r}, {c}) is unreachable by a loaded "
                    f"AGV from any pod spot; give it an aisle neighbour"
                )
        if station_assignment == "random" and not bool(round_trip.all()):
            # every pair the env may draw: name them all (the first few), not just one
            missing = (~round_trip).nonzero().tolist()
            shown = [
                f"pod spot {tuple(pods[p].tolist())} -> station {tuple(stations[s].tolist())}"
                for p, s in missing[:5]
            ]
            more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
            (r, c), (sr, sc) = pods[missing[0][0]].tolist(), stations[missing[0][1]].tolist()
            raise LayoutError(
                f"layout {self.name!r}: pod spot ({r}, {c}) has no loaded route to picking "
                f"station ({sr}, {sc}) and back, but station_assignment='random' may send it "
                f"there (loaded AGVs only use aisles); {len(missing)} unreachable pod-station "
                f"pairs: {', '.join(shown)}{more}. Connect each pod spot's aisles to those "
                f"stations, or use station_assignment=nearest"
            )
        return self

    def __repr__(self) -> str:
        height, width = self.shape
        return (
            f"WarehouseLayout(name={self.name!r}, shape=({height}, {width}), pods={self.num_pods}, "
            f"stations={self.num_stations}, start_cells={len(self.start_cells)})"
        )


@functools.cache
def _named_layout(name: str) -> WarehouseLayout:
    folder = resources.files("sdqn_torchrl.envs") / "layouts"
    path = folder / f"{name}.txt"
    if not path.is_file():
        raise LayoutError(
            f"unknown layout name {name!r}: shipped layouts are {WarehouseLayout.available()}"
        )
    return WarehouseLayout.from_ascii(path.read_text(), name=name)
