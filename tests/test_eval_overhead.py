"""``benchmarks/eval_overhead.py``: both loops run the same steps, the tables come out whole.

A short step cap, one repeat and small fleets: a few seconds.
"""

from __future__ import annotations

import pytest

from tests.benchmark_scripts import benchmark_script


@pytest.fixture(scope="module")
def script():
    with benchmark_script("eval_overhead") as module:
        yield module


def test_tables_have_a_row_per_loop_pair_and_fleet(script, tmp_path):
    out = tmp_path / "overhead.md"
    script.main(
        [
            "--rows", "paper:4", "--shields", "none", "pibt", "--jobs", "2", "--steps", "40",
            "--repeats", "1", "--scale-layout", "paper", "--scale-agvs", "2", "4",
            "--scale-planners", "pibt", "token_passing", "--scale-jobs", "1",
            "--scale-start", "5", "--scale-steps", "12", "--out", str(out),
        ]
    )  # fmt: skip
    text = out.read_text()
    assert text.count("| paper | 4 |") == 2  # one overhead row per shield
    assert "| 40 | 0/2 |" in text  # the bare loop replayed the evaluation's 40 steps
    planners = [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| ")]
    assert planners.count("| pibt") == 2 and planners.count("| token_passing") == 2
    assert "Load average" in text and "1.00x" in text


def test_counted_policy_counts_calls(script):
    from sdqn_torchrl.envs import RMFSEnv
    from sdqn_torchrl.modules import ShortestPathPolicy

    env = RMFSEnv("paper", num_agvs=1, batch_size=[1], seed=0, max_steps=20)
    policy = script.Counted(ShortestPathPolicy(env.layout))
    script.bare_loop(env, policy, 7, seed=0)
    assert policy.calls == 7
    assert script.layout_of("grid64").shape == (64, 64)  # the generated maps by name
    with pytest.raises(ValueError, match="unknown layout"):
        script.layout_of("no_such_layout_name")
