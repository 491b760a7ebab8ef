"""sdqn-pipeline end to end on a tiny budget: every stage's artefacts and the summary."""

from __future__ import annotations

import json

import pytest
from hydra import compose, initialize_config_dir

from sdqn_torchrl.apps._hydra import CONFIG_PATH
from sdqn_torchrl.apps.stages import run_pipeline
from sdqn_torchrl.training import stages

TINY = [
    "experiment=quickstart",
    "env.num_envs=4",
    "algo.total_frames=256",
    "algo.frames_per_batch=64",
    "algo.demo_frames=64",
    "algo.bc_updates=2",
    "algo.bc_updates_per_round=2",
    "algo.batch_size=16",
    "algo.buffer_size=500",
    "eval.jobs=1",
    "eval.max_steps=20",
    "collect.num_states=200",
    "distill.epochs=1",
    "distill.batch_size=32",
    "convert.sweep_scales=[1.0,7.0]",
    "convert.sweep_timesteps=[1,4]",
    "convert.sweep_spike_modes=[multi,single]",
    "convert.sweep_states=40",
    "export.energy_states=8",
    "progress=false",
    "logger=none",
]


def _cfg(overrides):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("pipeline")
    cfg = _cfg(TINY)
    lines = []
    summary = run_pipeline(cfg, run_dir, log=lines.append)
    table = (run_dir / "pipeline_summary.md").read_text()
    return cfg, run_dir, table, summary, lines


def test_every_stage_writes_its_artefacts(pipeline_run):
    _, run_dir, table, _, _ = pipeline_run
    for name in (
        "policy.pt",
        "trajectories/dataset.json",
        "student.pt",
        "distill.json",
        "snn.json",
        "conversion.md",
        "conversion.csv",
        "evaluation.json",
        "export/export.json",
        "export/speck_report.md",
        "export/policy.nir",
        "export/energy.md",
        "pipeline_summary.md",
    ):
        assert (run_dir / name).exists(), name
    assert "Speck verdict" in table and "CR (T=4, k=7, multi)" in table
    assert "ESTIMATED uJ / decision" in table


def test_progress_line_per_stage_and_a_headline_for_the_newcomer(pipeline_run):
    _, run_dir, _, summary, lines = pipeline_run
    stages_run = ["train", "collect", "distill", "convert", "evaluate", "export"]
    assert [line.split()[1].rstrip(":") for line in lines[::2]] == stages_run
    assert all(line.endswith("...") for line in lines[::2])
    assert all(line.rstrip().endswith(" s)") for line in lines[1::2])  # each with its time
    assert "Speck PASS" in lines[-1] and "CR " in lines[7]
    assert "| ANN |" in summary and "| SNN + safety filter (stay) |" in summary
    assert "Conversion rate" in summary and "Speck: PASS" in summary
    assert f"Artefacts: {run_dir}" in summary and "learning_curve.png" in summary
    assert "Total time:" in summary
    assert (run_dir / "pipeline_headline.md").read_text() == summary


def test_conversion_table_has_the_paper_layout(pipeline_run):
    _, run_dir, *_ = pipeline_run
    md = (run_dir / "conversion.md").read_text()
    for row in (
        "| raw | multi |",
        "| distilled | multi |",
        "| raw | single |",
        "| distilled | single |",
    ):
        assert row in md
    snn = json.loads((run_dir / "snn.json").read_text())
    assert snn["source"] == "student.pt" and 0.0 <= snn["conversion_rate"] <= 1.0


def test_snn_is_evaluated_with_the_safety_filter(pipeline_run):
    _, run_dir, *_ = pipeline_run
    ev = json.loads((run_dir / "evaluation.json").read_text())
    assert ev["snn"]["safety_filter"] is True and ev["snn"]["collisions"] == 0
    assert "ann" in ev


def test_export_stage_results(pipeline_run):
    _, run_dir, *_ = pipeline_run
    ex = json.loads((run_dir / "export" / "export.json").read_text())
    assert ex["speck_verdict"] == "PASS"
    assert ex["nir_exact"] is True
    assert "stub" in ex["samna"] or "not installed" in ex["samna"] or "real" in ex["samna"]


def test_stage_without_its_input_fails_clearly(tmp_path):
    cfg = _cfg(TINY)
    with pytest.raises(FileNotFoundError, match="policy.pt"):
        stages.stage_collect(cfg, tmp_path)


def test_wrong_policy_file_for_the_config(pipeline_run, tmp_path):
    cfg, run_dir, *_ = pipeline_run
    other = _cfg([*TINY, "env.num_actions=5"])
    from sdqn_torchrl.training import CheckpointMismatchError

    with pytest.raises(CheckpointMismatchError, match="num_actions"):
        stages.load_qnet(other, run_dir / "policy.pt")


def test_distillation_can_continue_from_the_student(pipeline_run):
    _, run_dir, *_ = pipeline_run
    cfg = _cfg([*TINY, "distill.init_from=student"])
    report = stages.stage_distill(cfg, run_dir)
    assert 0.0 <= report["final_agreement"] <= 1.0
    with pytest.raises(ValueError, match="init_from"):
        stages.stage_distill(_cfg([*TINY, "distill.init_from=nope"]), run_dir)


def test_snn_aware_finetuning_stage_alone(pipeline_run):
    _, run_dir, *_ = pipeline_run
    over = [*TINY, "distill.init_from=student", "distill.epochs=0", "distill.snn_epochs=1"]
    report = stages.stage_distill(_cfg(over), run_dir)
    tuned = report["snn_finetune"]
    assert tuned["config"]["first_layer_scale"] == 7.0 and tuned["config"]["timesteps"] == 4
    assert len(tuned["history"]) == 1 and 0.0 <= tuned["final_agreement"] <= 1.0
    saved = json.loads((run_dir / "distill.json").read_text())
    assert saved["snn_finetune"]["best_epoch"] in (0, 1)
    assert "| SNN-aware fine-tuning | teacher/SNN final agreement" in stages.summary_table(run_dir)
    with pytest.raises(ValueError, match="distill.epochs=0 skips distillation"):
        stages.stage_distill(_cfg([*TINY, "distill.epochs=0"]), run_dir)


def test_a_dataset_collected_differently_is_not_reused(pipeline_run):
    _, run_dir, *_ = pipeline_run
    for override, named in (
        ("collect.num_states=300", "num_states: dataset 200 vs config 300"),
        ("collect.seed=1", "collect.seed=777"),
        ("collect.epsilon=0.1", "epsilon: dataset 0.05 vs config 0.1"),
    ):
        with pytest.raises(ValueError, match="collected with other settings") as err:
            stages.stage_convert(_cfg([*TINY, override]), run_dir)
        assert named in str(err.value) and "delete the folder" in str(err.value)
