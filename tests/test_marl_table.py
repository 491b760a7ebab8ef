"""``benchmarks/marl_table.py``: every learner of a fleet size trains on the same setup.

Config composition only (nothing trains): a few seconds.
"""

from __future__ import annotations

import pytest

from tests.benchmark_scripts import benchmark_script


@pytest.fixture(scope="module")
def script():
    with benchmark_script("marl_table") as module:
        yield module


def test_every_learner_composes_the_shielded_preset_s_setup(script):
    plan = [(learner, 2, shield) for shield in ("pibt", "none") for learner in script.LEARNERS]
    script.check_same_setup(plan, {2: 4096})  # raises SystemExit naming a difference
    cfg = script.compose(script.train_overrides("mappo", 2, 4096, "pibt"))
    assert (cfg.algo.shield, cfg.algo.step_cost, cfg.eval.pibt_mode) == ("pibt", 0.01, "replan")
    cfg = script.compose(script.train_overrides("qmix", 2, 4096, "none"))
    assert (cfg.algo.shield, cfg.eval.safety_fallback, cfg.algo.eps_frames) == (
        "none",
        "stay",
        2048,
    )


def test_a_learner_on_another_setup_is_refused(script, monkeypatch):
    original = script.train_overrides

    def drifted(learner, agvs, frames, shield, every=None):
        extra = ["shaping.distance=manhattan"] if learner == "ippo" else []
        return [*original(learner, agvs, frames, shield, every), *extra]

    monkeypatch.setattr(script, "train_overrides", drifted)
    with pytest.raises(SystemExit, match="ippo.*shaping"):
        script.check_same_setup([("ddqn", 2, "pibt"), ("ippo", 2, "pibt")], {2: 4096})
