"""The pipeline's file helpers and tables, on hand-written artefacts (no training)."""

from __future__ import annotations

import json

import pytest

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.pipeline import shields_table, summary_table
from sdqn_torchrl.pipeline._common import output_suffix, policy_file
from sdqn_torchrl.pipeline.evaluate import _shield_spec


def test_output_suffix_refuses_path_characters():
    assert output_suffix(None) == "" and output_suffix("_k5.T16") == "_k5.T16"
    with pytest.raises(ValueError, match="may hold only letters, digits"):
        output_suffix("../x")


def test_shield_names_map_to_fallback_and_age():
    cfg = TrainConfig()
    cfg.eval.pibt_age_fallback = 25
    assert _shield_spec(cfg, "stay") == ("stay", None)
    assert _shield_spec(cfg, "pibt") == ("pibt", 25)
    assert _shield_spec(cfg, "pibt:7") == ("pibt", 7)
    assert _shield_spec(cfg, "pibt:none") == ("pibt", None)
    with pytest.raises(ValueError, match="eval.shields entries must be"):
        _shield_spec(cfg, "pibt:soon")


def test_the_snn_is_reported_against_the_file_it_was_converted_from(tmp_path):
    (tmp_path / "snn.json").write_text(json.dumps({"source": "student.pt"}))
    teacher = tmp_path / "policy_best.pt"
    assert policy_file("ann", tmp_path, teacher) == teacher
    assert policy_file("snn", tmp_path, teacher) == tmp_path / "student.pt"
    assert policy_file("student", tmp_path, teacher) == tmp_path / "student.pt"


def _metrics(**kw):
    base = {
        "jobs": 4,
        "completion_degree": 0.5,
        "finished_fraction": 0.5,
        "action_length": 120.0,
        "makespan": 60.0,
        "override_rate": 0.125,
        "collisions": 0.0,
        "safety_overrides": 2.0,
    }
    return {**base, **kw}


def test_shields_table_has_one_row_per_policy_and_shield():
    data = {"results": {"ann": {"stay": _metrics(), "pibt": _metrics(completion_degree=1.0)}}}
    rows = shields_table(data).splitlines()[2:]
    assert rows == [
        "| ann | stay | 4 | 50.00% | 2/4 | 120.0 | 60.0 | 12.50% | 0.0 |",
        "| ann | pibt | 4 | 100.00% | 2/4 | 120.0 | 60.0 | 12.50% | 0.0 |",
    ]


def test_summary_table_lists_the_stages_that_ran(tmp_path):
    assert summary_table(tmp_path).splitlines()[2:] == []  # nothing ran yet
    stream = {"stream": "test", "jobs": 4}
    (tmp_path / "evaluation.json").write_text(
        json.dumps({"snn": {**_metrics(), "job_stream": stream}})
    )
    (tmp_path / "snn.json").write_text(
        json.dumps(
            {
                "timesteps": 4,
                "first_layer_scale": 7.0,
                "spike_mode": "multi",
                "conversion_rate": 0.995,
                "tied_fraction": 0.001,
            }
        )
    )
    table = summary_table(tmp_path)
    assert "| evaluate snn (4 test jobs) | completion degree | 0.5 |" in table
    assert "| convert | CR (T=4, k=7, multi) | 0.995 |" in table
    assert "export" not in table  # a stage that did not run has no row
