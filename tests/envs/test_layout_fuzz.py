"""Layout fuzzing: generated warehouses with walls, pods, stations and start cells.

Valid maps: every simulator invariant holds under random actions for 1-32 AGVs, straight into
the env (physics) and behind the :class:`~sdqn_torchrl.transforms.SafetyFilter` with the
stranding mask (then no loaded AGV is ever stranded either). Invalid maps: always a
:class:`~sdqn_torchrl.envs.LayoutError` (never another exception) that names the row and column
when the problem is one cell or row. 160 valid + 120 invalid maps per run.
"""

from __future__ import annotations

import re

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from sdqn_torchrl.envs import LayoutError, RMFSEnv, WarehouseLayout
from sdqn_torchrl.envs.invariants import InvariantChecker
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules import ShortestPathPolicy
from sdqn_torchrl.transforms import SafetyFilter


@st.composite
def valid_layouts(draw, max_agvs: int = 32):
    """``(text, num_agvs)``: blocks of pods between one-cell aisles, some pods turned into walls,
    an optional wall frame, a station row under the bottom aisle, ``@`` start cells."""
    # pod block size: every pod touches an aisle (no 3x3 block with a buried centre)
    bh = draw(st.integers(1, 3))
    bw = draw(st.integers(1, 3 if bh < 3 else 2))
    nr, nc = draw(st.integers(1, 4)), draw(st.integers(1, 5))  # blocks per column / row
    height, width = nr * (bh + 1) + 1, nc * (bw + 1) + 1
    rows = [
        ["." if r % (bh + 1) == 0 or c % (bw + 1) == 0 else "P" for c in range(width)]
        for r in range(height)
    ]
    pods = [(r, c) for r in range(height) for c in range(width) if rows[r][c] == "P"]
    keep = draw(st.sampled_from(pods))
    for r, c in pods:  # walls (and aisles) in place of some pods; one pod always stays
        if (r, c) != keep:
            rows[r][c] = draw(st.sampled_from("PPPP#."))
    # a row of stations below the bottom aisle, walls or aisles between them
    stations = draw(st.lists(st.integers(0, width - 1), min_size=1, max_size=4, unique=True))
    filler = draw(st.sampled_from("#."))
    rows.append(["S" if c in stations else filler for c in range(width)])
    if draw(st.booleans()):  # a wall frame
        rows = [["#"] * (width + 2)] + [["#", *row, "#"] for row in rows] + [["#"] * (width + 2)]
    aisles = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == "."]
    n_starts = draw(st.integers(1, max(1, min(max_agvs, len(aisles) * 2 // 3))))
    starts = draw(
        st.lists(st.sampled_from(aisles), min_size=n_starts, max_size=n_starts, unique=True)
    )
    for r, c in starts:
        rows[r][c] = "@"
    num_agvs = draw(st.integers(1, len(starts)))
    return "\n".join("".join(row) for row in rows), num_agvs


@st.composite
def invalid_layouts(draw):
    """``(text, num_agvs, expected)``: ``expected`` is a regex the LayoutError must match."""
    text, _ = draw(valid_layouts(max_agvs=8))
    rows = [list(row) for row in text.splitlines()]
    height, width = len(rows), len(rows[0])
    kind = draw(
        st.sampled_from(
            [
                "char",
                "ragged",
                "no_station",
                "no_pod",
                "no_aisle",
                "agvs",
                "walled_pod",
                "walled_start",
                "empty",
            ]
        )
    )
    r, c = draw(st.integers(0, height - 1)), draw(st.integers(0, width - 1))
    if kind == "char":
        rows[r][c] = draw(st.sampled_from("xX*0 ~sp|"))
        if rows[r][c] == " " and c in (0, width - 1):  # stripped like indentation: a short row
            return _join(rows), 1, rf"not rectangular: row {r} has {width - 1} cells"
        return _join(rows), 1, rf"unknown character .* at row {r}, column {c}"
    if kind == "ragged":
        extra = draw(st.sampled_from([".", "P", "#"]))
        rows[r] = rows[r] + [extra] if draw(st.booleans()) or width == 1 else rows[r][:-1]
        # with two rows either one is the odd one; with more, the changed one
        return _join(rows), 1, rf"not rectangular: row {r if height > 2 else '[01]'}"
    if kind == "no_station":
        rows = [["." if ch == "S" else ch for ch in row] for row in rows]
        return _join(rows), 1, r"no picking station"
    if kind == "no_pod":
        rows = [["#" if ch == "P" else ch for ch in row] for row in rows]
        return _join(rows), 1, r"no pod storage spot"
    if kind == "no_aisle":
        rows = [["#" if ch in ".@" else ch for ch in row] for row in rows]
        return _join(rows), 1, r"no aisle cell"
    if kind == "agvs":
        starts = sum(ch == "@" for row in rows for ch in row)
        return _join(rows), starts + draw(st.integers(1, 40)), rf"has {starts} AGV start cells"
    if kind == "walled_pod":
        # a pod in a wall box: unreachable; the error names a cell
        box = [["#"] * 3, ["#", "P", "#"], ["#"] * 3]
        rows = [row + ["#"] * 3 for row in rows] + [["#"] * (width + 3)]
        for i in range(3):
            rows[i][width : width + 3] = box[i]
        return _join(rows), 1, r"\(\d+, \d+\)"
    if kind == "walled_start":
        # a start cell (last in reading order) in a wall box: an AGV there reaches no pod
        rows += [["#"] * width, ["#", "@", "#", *["#"] * (width - 3)], ["#"] * width]
        return _join(rows), 1, rf"start cell \({height + 1}, 1\) is cut off"
    return draw(st.sampled_from(["", "\n\n", "# only a comment\n"])), 1, r"is empty"


@st.composite
def split_layouts(draw):
    """``(text, num_agvs)``: a valid map whose aisles a column of pods ("fence") splits in two
    for *loaded* AGVs (unloaded ones drive under it), a station on each side. Every pod reaches
    some station loaded, so ``station_assignment="nearest"`` is fine, but pods of one side
    cannot reach the other side's stations: ``"random"`` would make unfinishable jobs."""
    bh = draw(st.integers(1, 2))  # every pod beside the fence still touches an aisle row
    bw = draw(st.integers(1, 3))
    nr, nc = draw(st.integers(1, 4)), draw(st.integers(2, 5))
    height, width = nr * (bh + 1) + 1, nc * (bw + 1) + 1
    rows = [
        ["." if r % (bh + 1) == 0 or c % (bw + 1) == 0 else "P" for c in range(width)]
        for r in range(height)
    ]
    fence = (bw + 1) * draw(st.integers(1, nc - 1))  # an inner aisle column
    for r in range(height):  # pods on the aisle rows (they touch both sides), walls between
        rows[r][fence] = "P" if r % (bh + 1) == 0 else "#"
    left = draw(st.integers(0, fence - 1))
    right = draw(st.integers(fence + 1, width - 1))
    extra = draw(st.lists(st.integers(0, width - 1), max_size=2, unique=True))
    stations = {left, right, *extra} - {fence}
    filler = draw(st.sampled_from("#."))
    rows.append(["S" if c in stations else filler for c in range(width)])
    rows[-1][fence] = "#"
    aisles = [(r, c) for r, row in enumerate(rows) for c, ch in enumerate(row) if ch == "."]
    starts = draw(st.lists(st.sampled_from(aisles), min_size=1, max_size=8, unique=True))
    for r, c in starts:
        rows[r][c] = "@"
    return _join(rows), draw(st.integers(1, len(starts)))


def _join(rows):
    return "\n".join("".join(row) for row in rows)


def _check_run(layout, num_agvs, filtered, seed, steps=12, num_envs=2):
    base = RMFSEnv(layout, num_agvs=num_agvs, batch_size=[num_envs], seed=seed, max_steps=1000)
    env = TransformedEnv(base, SafetyFilter()) if filtered else base
    checker = InvariantChecker(layout, stranding=filtered)
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    with torch.no_grad():
        for _ in range(steps):
            td["agents", "action"] = torch.randint(5, (num_envs, num_agvs), generator=gen)
            td = env.step(td)
            violations = {k: v for k, v in checker.check(td, td["next"]).items() if v}
            assert not violations, (violations, layout)
            td = step_mdp(td)


@settings(max_examples=160, deadline=None, suppress_health_check=list(HealthCheck))
@given(spec=valid_layouts(), seed=st.integers(0, 2**16), filtered=st.booleans())
def test_generated_valid_layouts_keep_every_invariant(spec, seed, filtered):
    text, num_agvs = spec
    layout = WarehouseLayout.from_ascii(text)  # the generator only makes valid maps
    assert layout.num_pods >= 1 and len(layout.start_cells) >= num_agvs
    _check_run(layout, num_agvs, filtered, seed)


@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
@given(spec=invalid_layouts())
def test_generated_invalid_layouts_raise_a_layout_error_naming_the_cell(spec):
    text, num_agvs, expected = spec
    try:
        layout = WarehouseLayout.from_ascii(text)
        RMFSEnv(layout, num_agvs=num_agvs)
    except LayoutError as err:
        # ``expected`` names the row (and column / cell) for every one-row or one-cell problem
        assert re.search(expected, str(err)), (str(err), expected, text)
    else:
        raise AssertionError(f"no LayoutError for\n{text}\nwith {num_agvs} AGVs")


def test_the_strategies_cover_walls_stations_and_many_agvs():
    """The valid strategy is not vacuous: it makes walls, several stations and 32-AGV fleets."""
    seen = {"walls": False, "stations>1": False, "agvs>=16": False}

    @settings(max_examples=150, deadline=None, database=None)
    @given(spec=valid_layouts())
    def collect(spec):
        text, num_agvs = spec
        seen["walls"] |= "#" in text
        seen["stations>1"] |= text.count("S") > 1
        seen["agvs>=16"] |= num_agvs >= 16

    collect()
    assert all(seen.values()), seen


_INF = 1 << 30


def _finishable(layout, station_assignment):
    """Every job finishable, by breadth-first distances (independent of ``validate``'s
    component labels): each start cell reaches each pod unloaded; each pod has a loaded round
    trip to every station it can be assigned (all with ``random``, one with ``nearest``); and
    every station is reachable loaded from some pod."""
    width = layout.shape[1]
    unloaded = layout.distance_fields(loaded=False)
    loaded = layout.distance_fields(loaded=True)
    pods, stations = layout.pod_cells, layout.station_cells
    pod_idx = pods[:, 0] * width + pods[:, 1]
    st_idx = stations[:, 0] * width + stations[:, 1]
    for r, c in layout.start_cells:
        if bool((unloaded[pod_idx, r, c] >= _INF).any()):
            return False
    there = loaded[st_idx][:, pods[:, 0], pods[:, 1]] < _INF  # [S, P]: pod -> station
    back = loaded[pod_idx][:, stations[:, 0], stations[:, 1]].T < _INF  # [S, P]: station -> pod
    trip = there & back
    if not bool(trip.any(1).all()):
        return False
    return bool(trip.all()) if station_assignment == "random" else bool(trip.any(0).all())


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    spec=st.one_of(valid_layouts(max_agvs=8), split_layouts()),
    assignment=st.sampled_from(["random", "nearest"]),
)
def test_validation_accepts_exactly_the_maps_whose_jobs_can_be_finished(spec, assignment):
    """``validate(station_assignment=...)`` passes iff the distance oracle says every job of
    that assignment can be finished; otherwise a LayoutError names the pod and the station."""
    text, num_agvs = spec
    layout = WarehouseLayout.from_ascii(text, validate=False)
    try:
        layout.validate(num_agvs=num_agvs, station_assignment=assignment)
    except LayoutError as err:
        assert not _finishable(layout, assignment), (str(err), text)
        if _finishable(layout, "nearest"):  # only the random assignment's trips are missing
            named = r"pod spot \(\d+, \d+\) .* picking station \(\d+, \d+\)"
            assert re.search(named, str(err)) and "station_assignment=nearest" in str(err)
        else:
            assert re.search(r"\(\d+, \d+\)", str(err)), str(err)
    else:
        assert _finishable(layout, assignment), (assignment, text)


def test_the_split_strategy_makes_maps_that_only_random_assignment_rejects():
    counts = {"rejected by random": 0, "accepted by nearest": 0}

    @settings(max_examples=40, deadline=None, database=None)
    @given(spec=split_layouts())
    def collect(spec):
        layout = WarehouseLayout.from_ascii(spec[0], validate=False)
        layout.validate(station_assignment="nearest")
        counts["accepted by nearest"] += 1
        try:
            layout.validate(station_assignment="random")
        except LayoutError:
            counts["rejected by random"] += 1

    collect()
    assert counts["rejected by random"] >= 30 and counts["accepted by nearest"] == 40, counts


def test_an_env_with_random_stations_refuses_a_split_map_and_nearest_finishes_it():
    # column 3 is a fence for loaded AGVs; pod (1, 1) only reaches station (2, 0)
    layout = WarehouseLayout.from_ascii("@..P..\n.P.P.P\nS..P.S\n", validate=False)
    with pytest.raises(LayoutError, match=r"pod spot \(1, 1\) .* station \(2, 5\)"):
        RMFSEnv(layout, num_agvs=1)
    env = RMFSEnv(layout, num_agvs=1, batch_size=[2], seed=0, station_assignment="nearest")
    metrics = evaluate_policy(env, ShortestPathPolicy(env.layout))
    assert metrics.summary()["completion_degree"] == 1.0


@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    spec=st.one_of(valid_layouts(max_agvs=1), split_layouts()),
    seed=st.integers(0, 2**16),
)
def test_a_planner_finishes_every_job_a_validated_map_allows(spec, seed):
    """End to end: one AGV following shortest paths completes the whole job (every pod) on any
    map the env accepts, with the station assignment that map allows."""
    text, _ = spec
    layout = WarehouseLayout.from_ascii(text, validate=False)
    try:
        layout.validate(station_assignment="random")
        assignment = "random"
    except LayoutError:
        assignment = "nearest"
    env = RMFSEnv(layout, num_agvs=1, batch_size=[1], seed=seed, station_assignment=assignment)
    metrics = evaluate_policy(env, ShortestPathPolicy(env.layout, seed=seed))
    assert metrics.summary()["completion_degree"] == 1.0, (assignment, text)
