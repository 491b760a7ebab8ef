"""make_planner: planners by name, imported lazily, with a clear error for absent ones."""

from __future__ import annotations

import pytest

from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules import PLANNERS, ShortestPathPolicy, make_planner


def test_shortest_path_by_name_passes_its_arguments():
    planner = make_planner("shortest_path", "paper", detour_prob=0.0, seed=3)
    assert isinstance(planner, ShortestPathPolicy) and planner.detour_prob == 0.0
    env = RMFSEnv("paper", num_agvs=2, seed=0)
    td = env.rollout(20, planner, break_when_any_done=False)
    assert not bool(td["next", "agents", "collision"].any())


def test_every_registered_name_builds_or_says_which_module_is_missing():
    for name in PLANNERS:
        try:
            planner = make_planner(name, "paper")
        except ValueError as err:
            assert PLANNERS[name].split(":")[0] in str(err) and "available" in str(err)
        else:
            assert planner.out_keys == [("agents", "action")]


def test_absent_module_fails_clearly(monkeypatch):
    monkeypatch.setitem(PLANNERS, "future", "sdqn_torchrl.modules.not_written_yet:FuturePolicy")
    with pytest.raises(ValueError, match="not_written_yet.*does not have.*shortest_path"):
        make_planner("future", "paper")


def test_a_broken_import_inside_a_planner_module_is_not_hidden(monkeypatch, tmp_path):
    (tmp_path / "broken_planner_mod.py").write_text("import a_package_that_does_not_exist\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(PLANNERS, "broken", "broken_planner_mod:Policy")
    with pytest.raises(ModuleNotFoundError, match="a_package_that_does_not_exist"):
        make_planner("broken", "paper")


def test_unknown_name():
    with pytest.raises(ValueError, match="unknown planner 'astar'"):
        make_planner("astar", "paper")
