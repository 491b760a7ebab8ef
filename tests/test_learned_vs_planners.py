"""``benchmarks/learned_vs_planners.py``: its rows run the same jobs, its errors name the folder.

Planner rows only (no network is loaded), one job, a short step cap: a few seconds.
"""

from __future__ import annotations

import json

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from tests.benchmark_scripts import benchmark_script


@pytest.fixture(scope="module")
def script():
    with benchmark_script("learned_vs_planners") as module:
        yield module


def test_planner_rows_share_the_jobs(script, tmp_path):
    out = tmp_path / "table.md"
    rows = script.main(
        ["--agvs", "2", "--jobs", "1", "--max-steps", "40", "--policies", "pibt", "token_passing",
         "--out", str(out)]
    )  # fmt: skip
    assert [(r["policy"], r["shield"]) for r in rows] == [
        ("pibt", "none"),
        ("token_passing", "none"),
    ]
    # the same jobs: one job stream, one env seed, the same pod orders
    assert len({r["jobs_fingerprint"] for r in rows}) == 1
    assert len({json.dumps(r["job_stream"]) for r in rows}) == 1
    assert rows[0]["job_stream"]["test_seed"] == 54321  # the config's eval.test_seed
    assert all(r["steps"] == 40 and r["jobs"] == 1 for r in rows)
    assert all(r["collisions"] == 0 for r in rows)
    text = out.read_text()
    assert text.startswith("# Learned fleets vs planners")
    assert "Command: `python benchmarks/learned_vs_planners.py --agvs 2" in text
    assert "CPU: " in text and "load average" in text
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| AGVs | policy |"))
    table = [line for line in lines[start:] if line.startswith("| 2 | ")]
    assert [line.split(" | ")[1] for line in table] == ["pibt", "token_passing"]
    fingerprint = rows[0]["jobs_fingerprint"]
    assert all(f"1 ({fingerprint})" in line for line in table)
    saved = json.loads(out.with_suffix(".json").read_text())
    assert [r["policy"] for r in saved["rows"]] == ["pibt", "token_passing"]


def test_job_seed_changes_the_jobs(script, tmp_path):
    rows = script.main(
        ["--agvs", "2", "--jobs", "1", "--max-steps", "2", "--policies", "pibt", "--job-seed", "7",
         "--out", str(tmp_path / "t.md")]
    )  # fmt: skip
    default = script.main(
        ["--agvs", "2", "--jobs", "1", "--max-steps", "2", "--policies", "pibt",
         "--out", str(tmp_path / "d.md")]
    )  # fmt: skip
    assert rows[0]["job_stream"]["test_seed"] == 7
    assert rows[0]["jobs_fingerprint"] != default[0]["jobs_fingerprint"]


def test_missing_network_names_the_folder(script, tmp_path):
    empty = tmp_path / "no_run"
    empty.mkdir()
    with pytest.raises(SystemExit, match="no_run") as err:
        script.main(["--agvs", "2", "--policies", "ann", "snn", "--source", f"2={empty}",
                     "--out", str(tmp_path / "x.md")])  # fmt: skip
    message = str(err.value)
    assert "policy.pt" in message and "snn.json" in message
    assert not (tmp_path / "x.md").exists()  # nothing ran


def test_planner_seeds_give_one_pibt_row_per_seed_and_their_mean(script, tmp_path):
    out = tmp_path / "seeds.md"
    rows = script.main(
        ["--agvs", "2", "--jobs", "2", "--max-steps", "30", "--policies", "pibt",
         "--planner-seeds", "3", "--out", str(out)]
    )  # fmt: skip
    assert [r["planner_seed"] for r in rows] == [0, 1, 2]  # cfg.seed = 0 onwards
    assert len({r["jobs_fingerprint"] for r in rows}) == 1  # every seed plays the same jobs
    text = out.read_text()
    assert "| 2 | pibt (seed 1) | none |" in text
    # 30 steps finish no job: the summary says so instead of averaging nothing
    assert "- 2 AGVs, pibt over 3 seeds: no seed finished every job" in text
    with pytest.raises(SystemExit, match="--planner-seeds must be >= 1"):
        script.main(["--agvs", "2", "--policies", "pibt", "--planner-seeds", "0"])


def test_seed_summary_averages_the_seeds_that_finished_every_job(script):
    base = {"agvs": 8, "policy": "pibt", "jobs": 10, "planner_seeds": 3}
    rows = [
        {**base, "planner_seed": 0, "finished": 10, "action_length": 4000.0},
        {**base, "planner_seed": 1, "finished": 10, "action_length": 4100.0},
        {**base, "planner_seed": 2, "finished": 9, "action_length": 3000.0},
    ]
    (line,) = [ln for ln in script.seed_summary(rows) if ln]
    assert line == (
        "- 8 AGVs, pibt over 3 seeds: mean action length 4,050.0 (range 4,000.0 to 4,100.0); "
        "seeds with an unfinished job: 2."
    )


def test_shield_seeds_seed_the_pibt_shield_and_get_their_own_summary(script, monkeypatch):
    from sdqn_torchrl.transforms import SafetyFilter

    seen = []
    init = SafetyFilter.__init__

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get("pibt_seed"))
        init(self, *args, **kwargs)

    monkeypatch.setattr(SafetyFilter, "__init__", spy)
    cfg = script.compose_config(2, ["eval.test_jobs=1", "eval.max_steps=20"])

    class RandomValues(TensorDictModuleBase):
        in_keys, out_keys = [("agents", "position")], [("agents", "action")]

        def forward(self, td):
            values = torch.rand(td["agents", "position"].shape[:-1] + (5,))
            td["agents", "action_value"] = values
            td["agents", "action"] = values.argmax(-1)
            return td

    policy = RandomValues()
    rows = []
    for seed in (0, 3):
        row = script.run_row(cfg, "ann", "pibt", policy, None, shield_seed=seed)
        rows.append({**row, "shield_seed": seed, "shield_seeds": 2})
    assert [s for s in seen if s is not None] == [0, 3]
    (line,) = [ln for ln in script.seed_summary(rows) if ln]
    assert line.startswith("- 2 AGVs, ann behind the pibt shield over 2 shield seeds: ")
    with pytest.raises(SystemExit, match="--shield-seeds must be >= 1"):
        script.main(["--agvs", "2", "--policies", "pibt", "--shield-seeds", "0"])


def test_snn_source_takes_the_snn_from_another_folder(script):
    fleets = script.parse_sources(["8=runs/ann"], ["8=eval.pibt_mode=minimal"], ["8=runs/snn"])
    assert (fleets[8].teacher, fleets[8].snn) == ("runs/ann", "runs/snn")
    assert fleets[8].overrides[-1] == "eval.pibt_mode=minimal"
    with pytest.raises(SystemExit, match="--snn-source takes N=DIR"):
        script.parse_sources([], [], ["runs/snn"])
