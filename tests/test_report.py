"""sdqn-report: tables from run files, "not run" rows, the paper's numbers as in its tables."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from sdqn_torchrl.config import ReportConfig
from sdqn_torchrl.report import architecture_rows, build_report

ROOT = Path(__file__).resolve().parents[1]
PAPER_TEX = Path("/work/shared/paper/sdqn-rmfs.tex")


def _paper_yaml():
    return OmegaConf.load(ROOT / "conf" / "report" / "paper.yaml")


def test_architecture_is_the_papers_table1():
    rows, total = architecture_rows(5, 5)
    paper = _paper_yaml().paper.table1
    assert [r["shape"] for r in rows] == [p.shape.replace("5(4)", "5") for p in paper]
    assert [r["components"] for r in rows] == [p.components for p in paper]
    assert total == sum(r["params"] for r in rows)


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's source is not on this machine")
def test_paper_numbers_are_transcribed_from_the_tex_tables():
    tex = PAPER_TEX.read_text()
    table2 = tex[tex.index("label{table.ablation}") - 3000 : tex.index("label{table.ablation}")]
    for row in _paper_yaml().paper.table2:
        for cr in row.cr:
            assert f"{cr:.2f}" in table2, (row.agvs, cr)
        for job in row.job:
            assert job.replace(" / --", "") in table2, (row.agvs, job)
    table3 = tex[tex.index("label{table.power}") - 2500 : tex.index("label{table.power}")]
    for row in _paper_yaml().paper.table3:
        value = row.energy_mJ.replace("e-3", r"\times10^{-3}")
        assert value in table3 and row.latency_ms in table3, row


def test_report_reads_runs_and_marks_missing_ones(tmp_path):
    run = tmp_path / "run2"
    run.mkdir()
    with (run / "conversion.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["sweep", "network", "spike_mode", "k", "timesteps", "cr"])
        w.writeheader()
        for k, cr in ((1.0, 0.3), (7.0, 0.991)):
            w.writerow(
                dict(
                    sweep="scale", network="distilled", spike_mode="multi", k=k, timesteps=4, cr=cr
                )
            )
        for t, cr in ((1, 0.5), (4, 0.991)):
            w.writerow(
                dict(
                    sweep="timesteps",
                    network="distilled",
                    spike_mode="multi",
                    k=7.0,
                    timesteps=t,
                    cr=cr,
                )
            )
    (run / "snn.json").write_text(json.dumps({"first_layer_scale": 7.0}))
    all_states = {"conversion_rate": 0.9876, "first_layer_scale": 7.0, "timesteps": 4}
    (run / "snn_all.json").write_text(json.dumps({**all_states, "states": 12345}))
    (run / "shields.json").write_text(
        json.dumps(
            {
                "results": {
                    "snn": {
                        "pibt": {
                            "jobs": 5,
                            "completion_degree": 1.0,
                            "finished_fraction": 1.0,
                            "action_length": 3777.5,
                            "override_rate": 0.0312,
                        }
                    }
                }
            }
        )
    )
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "fleet_runs": {"2": str(run), "8": None},
            "cl_runs": [{"agvs": 2, "cl": 1, "eval_csv": None}],
            "algorithm_runs": {"A2C": {"cl": 10, "eval_csv": None}},
            "paper": _paper_yaml().paper,
        },
    )
    text = build_report(cfg).read_text()
    assert "99.10" in text and "3,777.5" in text and "3.12" in text  # CR, length, override %
    assert "98.76 (k=7, T=4, 12,345" in text  # the deployed SNN on all held-out states
    assert re.search(r"\| 8 \| no \| not run", text)  # missing fleet run
    assert "2 AGV, CL=1 | not run" in text and "A2C (CL=10) | not run" in text
    assert "93.17 / 3940.52" in text  # the paper's distilled SNN at the deployed k=7, 2 AGVs
    assert (tmp_path / "out" / "cr_vs_timesteps.png").is_file()


def test_a_fleet_size_may_read_several_run_directories_newest_first(tmp_path):
    def shields(run, policy, length):
        run.mkdir()
        row = {"jobs": 5, "completion_degree": 1.0, "finished_fraction": 1.0}
        (run / "shields.json").write_text(
            json.dumps({"results": {policy: {"pibt": {**row, "action_length": length}}}})
        )

    new, old = tmp_path / "v2", tmp_path / "v1"
    shields(new, "snn", 4444.5)
    shields(old, "snn", 5555.5)  # superseded by the newer directory's SNN row
    data = json.loads((old / "shields.json").read_text())
    data["results"]["ann"] = {
        "pibt": {"jobs": 5, "completion_degree": 1.0, "action_length": 4321.5}
    }
    (old / "shields.json").write_text(json.dumps(data))
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "fleet_runs": {"8": [str(new), str(old)]},
            "paper": _paper_yaml().paper,
        },
    )
    text = build_report(cfg).read_text()
    assert "4,444.5" in text and "4,321.5" in text  # the new SNN row, the old ANN row
    assert "5,555.5" not in text
    assert f"`{new / 'shields.json'}`" in text and f"`{old / 'shields.json'}`" in text


def test_a_cl_run_may_list_eval_csvs_newest_first(tmp_path):
    old = tmp_path / "old.csv"
    old.write_text("frames,completion_degree,action_length\n1000,0.25,nan\n")
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "cl_runs": [
                {"agvs": 2, "cl": 40, "eval_csv": [str(tmp_path / "missing.csv"), str(old)]},
                {"agvs": 2, "cl": 1, "eval_csv": [str(tmp_path / "missing.csv")]},
            ],
            "paper": _paper_yaml().paper,
        },
    )
    text = build_report(cfg).read_text()
    assert f"`{old}`" in text  # the first existing file of the list
    assert "2 AGV, CL=1 | not run" in text


def _eval_csv(path: Path, rows: list[tuple[int, float, float, float]]) -> Path:
    """frames, completion, legs, action length."""
    lines = ["frames,completion_degree,legs_completed,action_length"]
    lines += [f"{f},{c},{legs},{a}" for f, c, legs, a in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cl_curves_compare_at_the_stated_budget_and_flag_unequal_ones(tmp_path):
    long = _eval_csv(
        tmp_path / "cl40.csv",
        [(0, 0.0, 0.0, math.nan), (100, 0.5, 150, 3700), (200, 1.0, 300, 3600)],
    )
    short = _eval_csv(tmp_path / "cl1.csv", [(0, 0.0, 0.0, math.nan), (100, 0.0, 2.0, math.nan)])
    eight = _eval_csv(tmp_path / "8.csv", [(0, 0.0, 1.0, math.nan), (50, 0.0, 5.0, math.nan)])
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "cl_runs": [
                {"agvs": 1, "cl": 40, "eval_csv": str(long), "max_frames": 100},
                {"agvs": 1, "cl": 1, "eval_csv": str(short)},
                {"agvs": 8, "cl": 40, "eval_csv": str(eight)},
                {"agvs": 8, "cl": 1, "eval_csv": str(short), "note": "a longer run"},
            ],
            "paper": _paper_yaml().paper,
        },
    )
    text = build_report(cfg).read_text()
    # the CL=40 run is read only up to the CL=1 run's budget: its 100% at 200 frames is not shown
    assert "| 1 AGV, CL=40 | 100 (first of 200) | 50.00 | 50.00 | 150.0 | 150.0 |" in text
    assert "100.00" not in text.split("## Effect of the collision limit")[1].split("## DQN")[0]
    assert "* 1 AGV: same budget (CL=1 100, CL=40 100 frames)." in text
    assert "* 8 AGV: **budgets differ** (CL=1 100, CL=40 50 frames)" in text
    assert "(a longer run)" in text
    assert (tmp_path / "out" / "cl_curves.png").is_file()


def test_algorithm_comparison_states_its_budget_and_collision_limit(tmp_path):
    runs = {
        name: {
            "cl": 10,
            "eval_csv": str(_eval_csv(tmp_path / f"{name}.csv", [(0, 0, 0, 0), (96, 0, 1, 0)])),
        }
        for name in ("DDQN", "PPO")
    }
    base = {"out_dir": str(tmp_path / "out"), "paper": _paper_yaml().paper}
    cfg = OmegaConf.merge(OmegaConf.structured(ReportConfig), {**base, "algorithm_runs": runs})
    text = build_report(cfg).read_text()
    assert "Algorithms: same budget (DDQN 96, PPO 96 frames)." in text
    assert "Collision limits differ" not in text
    runs["PPO"]["cl"] = 40
    cfg = OmegaConf.merge(OmegaConf.structured(ReportConfig), {**base, "algorithm_runs": runs})
    assert "**Collision limits differ** ([10, 40])" in build_report(cfg).read_text()


def test_a_misspelt_curve_key_is_an_error_naming_the_known_ones(tmp_path):
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "cl_runs": [{"agvs": 1, "cl": 1, "eval_csv": None, "max_frame": 10}],
            "paper": _paper_yaml().paper,
        },
    )
    with pytest.raises(ValueError, match=r"cl_runs\[0\]: unknown key\(s\) \['max_frame'\]"):
        build_report(cfg)


def test_decision_latency_adds_the_shield_to_the_network_per_agv_decision(tmp_path):
    row = {
        "agvs": 4,
        "jobs": 10,
        "shield": "pibt",
        "network_ms_per_step": 80.0,  # 10 jobs x 4 AGVs = 40 decisions: 2,000 us each
        "planner_or_shield_ms_per_step": 2.0,  # 50 us per decision, 200 us per warehouse step
    }
    rows = [
        {**row, "policy": "snn"},
        {**row, "policy": "pibt", "shield": "none"},  # planner rows are not decisions of a net
    ]
    decisions = tmp_path / "learned_vs_planners.json"
    decisions.write_text(json.dumps({"header": {"cpu": "test CPU", "threads": 1}, "rows": rows}))
    cfg = OmegaConf.merge(
        OmegaConf.structured(ReportConfig),
        {
            "out_dir": str(tmp_path / "out"),
            "fleet_runs": {"4": None},
            "decisions": str(decisions),
            "paper": _paper_yaml().paper,
        },
    )
    text = build_report(cfg).read_text()
    section = text.split("Per decision including the PIBT shield")[1].split("Source:")[0]
    assert "| 4 | SNN | 2,000.0 | 50.0 | 2,050.0 | 2.4% | 200.0 | - | 66 |" in section
    assert "PIBT |" not in section  # only learned networks behind the shield
    missing = OmegaConf.merge(cfg, {"decisions": str(tmp_path / "absent.json")})
    assert "Decision latency with the shield: not run" in build_report(missing).read_text()
