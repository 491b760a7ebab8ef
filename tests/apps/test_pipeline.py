"""sdqn-pipeline end to end on a tiny budget: every stage's artefacts and the summary."""

from __future__ import annotations

import json

import pytest
import torch
from hydra import compose, initialize_config_dir

from sdqn_torchrl import pipeline
from sdqn_torchrl._io import file_sha256
from sdqn_torchrl.apps._hydra import CONFIG_PATH
from sdqn_torchrl.apps.stages import run_pipeline
from sdqn_torchrl.config import compose_run_config
from sdqn_torchrl.modules.low_precision import bf16_conv_supported
from sdqn_torchrl.training import stages
from sdqn_torchrl.training.distill import holdout_split
from sdqn_torchrl.training.policy_files import load_qnet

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
    "eval.test_jobs=2",
    "eval.max_steps=20",
    "collect.num_states=200",
    "distill.epochs=1",
    "distill.batch_size=32",
    "convert.sweep_scales=[1.0,7.0]",
    "convert.timesteps=4",  # the quickstart deploys T=16; these tests check the paper's T=4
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
        "config.json",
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


def test_a_stage_on_the_run_needs_none_of_its_overrides(pipeline_run):
    _, run_dir, *_ = pipeline_run
    given = ["progress=false", "eval.output_suffix=_composed"]  # no experiment=, no TINY
    cfg = _cfg(given)
    changed = compose_run_config(cfg, run_dir, overrides=given)
    # the quickstart's planes, actions and bias-free teacher, TINY's test jobs
    assert cfg.encoder.pod_map and cfg.env.num_actions == 4 and not cfg.model.bias
    assert changed["eval.test_jobs"] == 2 and cfg.eval.output_suffix == "_composed"
    result = pipeline.stage_evaluate(cfg, run_dir, which=("snn",))
    assert result["snn"]["jobs"] == 2 and (run_dir / "evaluation_composed.json").exists()


def test_progress_line_per_stage_and_a_headline_for_the_newcomer(pipeline_run):
    _, run_dir, _, summary, lines = pipeline_run
    stages_run = ["train", "collect", "distill", "convert", "evaluate", "export"]
    assert [line.split()[1].rstrip(":") for line in lines[::2]] == stages_run
    assert all(line.endswith("...") for line in lines[::2])
    assert all(line.rstrip().endswith(" s)") for line in lines[1::2])  # each with its time
    assert "Speck PASS" in lines[-1] and "CR " in lines[7]
    assert "| ANN |" in summary and "| SNN + safety filter (best_safe) |" in summary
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
    assert "tied at the top" in md and "Silent outputs" in md
    cfg = _cfg(TINY)
    snn = json.loads((run_dir / "snn.json").read_text())
    assert snn["source"] == "student.pt" and snn["states"] == 40
    # the recorded CR is the tie-aware CR of the deployed SNN on the first held-out states
    from sdqn_torchrl.snn import conversion_stats

    _, heldout = stages.load_dataset_split(cfg, run_dir)
    stats = conversion_stats(
        load_qnet(cfg, run_dir / "policy.pt"),
        pipeline.load_snn(cfg, run_dir),
        heldout["observation"][:40].float(),
    )
    assert snn["conversion_rate"] == stats["cr"]
    assert snn["tied_fraction"] == stats["tied_fraction"]


def test_snn_is_evaluated_with_the_safety_filter(pipeline_run):
    _, run_dir, *_ = pipeline_run
    ev = json.loads((run_dir / "evaluation.json").read_text())
    assert ev["snn"]["safety_filter"] is True and ev["snn"]["collisions"] == 0
    # reported numbers come from the test jobs (eval.test_jobs of them), not the validation ones
    for name in ("ann", "snn"):
        assert ev[name]["job_stream"]["stream"] == "test"
        assert ev[name]["jobs"] == 2 and len(ev[name]["jobs_detail"]["finished"]) == 2


def test_export_stage_results(pipeline_run):
    _, run_dir, *_ = pipeline_run
    ex = json.loads((run_dir / "export" / "export.json").read_text())
    assert ex["speck_verdict"] == "PASS"
    assert ex["nir_exact"] is True
    from sdqn_torchrl.export import samna_status

    assert ex["samna"] == samna_status().message()  # what this interpreter has, found
    assert samna_status().kind == "real" or "samna" not in __import__("sys").modules


def test_stage_without_its_input_fails_clearly(tmp_path):
    cfg = _cfg(TINY)
    with pytest.raises(FileNotFoundError, match="policy.pt"):
        stages.stage_collect(cfg, tmp_path)


def test_wrong_policy_file_for_the_config(pipeline_run, tmp_path):
    cfg, run_dir, *_ = pipeline_run
    other = _cfg([*TINY, "env.num_actions=5"])
    from sdqn_torchrl.training import CheckpointMismatchError

    with pytest.raises(CheckpointMismatchError, match="num_actions"):
        load_qnet(other, run_dir / "policy.pt")


def test_distillation_can_continue_from_the_student(pipeline_run):
    _, run_dir, *_ = pipeline_run
    cfg = _cfg([*TINY, "distill.init_from=student"])
    parent_hash = file_sha256(run_dir / "student.pt")
    parent_lineage = stages.read_lineage(run_dir / "student.pt")
    report = stages.stage_distill(cfg, run_dir)
    assert report["final_agreement"] == max(
        [report["initial_agreement"]] + [h["heldout_agreement"] for h in report["history"]]
    )  # keep-best returned the best epoch's student
    # lineage recorded automatically: parent file, its hash and the parent's own lineage
    lineage = stages.read_lineage(run_dir / "student.pt")
    assert lineage == json.loads((run_dir / "distill.json").read_text())["lineage"]
    assert lineage["init_from"]["kind"] == "student"
    assert lineage["init_from"]["sha256"] == parent_hash
    assert lineage["init_from"]["lineage"] == parent_lineage
    assert parent_lineage["init_from"]["kind"] == "teacher"
    assert [st["stage"] for st in lineage["stages"]] == ["distill"]
    assert lineage["stages"][0]["epochs"] == 1
    assert lineage["dataset"]["split"]["by"] == "episode"
    assert lineage["summary"].startswith("from a student: 1 distillation epochs")
    with pytest.raises(ValueError, match="init_from"):
        stages.stage_distill(_cfg([*TINY, "distill.init_from=nope"]), run_dir)


def test_snn_aware_finetuning_stage_alone(pipeline_run):
    _, run_dir, *_ = pipeline_run
    over = [*TINY, "distill.init_from=student", "distill.epochs=0", "distill.snn_epochs=1"]
    over.append("distill.snn_states=50")  # a random subset of the training split
    report = stages.stage_distill(_cfg(over), run_dir)
    tuned = report["snn_finetune"]
    assert tuned["num_train"] + tuned["num_heldout"] == 50
    assert report["lineage"]["stages"][-1]["states"] == 50
    assert tuned["config"]["first_layer_scale"] == 7.0 and tuned["config"]["timesteps"] == 4
    assert len(tuned["history"]) == 1
    saved = json.loads((run_dir / "distill.json").read_text())
    best = saved["snn_finetune"]["best_epoch"]
    # the lineage says whether keep-best accepted the SNN-aware epoch
    stage = saved["lineage"]["stages"][-1]
    assert stage["stage"] == "snn_finetune" and stage["accepted"] == (best == 1)
    assert ("accepted" if best == 1 else "rejected by keep-best") in saved["lineage"]["summary"]
    assert "| SNN-aware fine-tuning | teacher/SNN final agreement" in pipeline.summary_table(
        run_dir
    )
    with pytest.raises(ValueError, match="distill.epochs=0 skips distillation"):
        stages.stage_distill(_cfg([*TINY, "distill.epochs=0"]), run_dir)


def test_internal_holdout_by_episode(pipeline_run):
    _, run_dir, *_ = pipeline_run
    over = [*TINY, "distill.init_from=student", "distill.holdout_by=episode"]
    report = stages.stage_distill(_cfg([*over, "distill.snn_epochs=1"]), run_dir)
    train, _ = stages.load_dataset_split(_cfg(TINY), run_dir)
    episodes = train["episode"]
    # the internal held-out share of both stages is whole training episodes (10% of them)
    generator = torch.Generator().manual_seed(int(_cfg(TINY).seed))  # distill's split seed
    _, held, n_held = holdout_split(len(train), 0.1, generator, groups=episodes)
    assert report["config"]["holdout_by"] == "group" and report["num_heldout"] == n_held
    assert torch.isin(episodes, episodes[held]).sum() == n_held
    assert report["snn_finetune"]["config"]["holdout_by"] == "group"
    assert [st["holdout_by"] for st in report["lineage"]["stages"]] == ["episode", "episode"]
    with pytest.raises(ValueError, match="distill.holdout_by must be"):
        stages.stage_distill(_cfg([*TINY, "distill.holdout_by=job"]), run_dir)


def test_extra_trajectories_join_the_training_side_only(pipeline_run, tmp_path):
    import shutil

    from tensordict import TensorDict

    cfg, run_dir, *_ = pipeline_run
    other = tmp_path / "other"
    other.mkdir()
    for name in ("policy.pt", "policy_best.pt"):
        if (run_dir / name).exists():
            shutil.copy(run_dir / name, other / name)
    stages.stage_collect(_cfg([*TINY, "collect.seed=778"]), other)
    over = [*TINY, "distill.init_from=student", "distill.holdout_by=episode"]
    report = stages.stage_distill(_cfg([*over, f"distill.extra_trajectories=[{other}]"]), run_dir)
    train, heldout = stages.load_dataset_split(cfg, run_dir)
    # every state of the other collection (both of its sides) is a training state
    assert report["num_train"] + report["num_heldout"] == len(train) + 200
    (record,) = report["lineage"]["extra_trajectories"]
    assert record["collect_seed"] == 778 and record["states"] == 200
    assert report["lineage"]["trained_on"] == {
        "train_states": len(train) + 200,
        "heldout_states_unused": len(heldout),
    }
    # the run's own stream (its held-out episodes) is refused
    with pytest.raises(ValueError, match="collect.seed=777, the job stream of this run"):
        stages.stage_distill(
            _cfg([*over, f"distill.extra_trajectories=[{run_dir / 'trajectories'}]"]), run_dir
        )
    # labels of another network are refused
    forged = tmp_path / "forged"
    shutil.copytree(other / "trajectories", forged)
    meta = json.loads((forged / "dataset.json").read_text())
    meta["seed"] = 779
    (forged / "dataset.json").write_text(json.dumps(meta))
    states = TensorDict.load_memmap(forged / "states")
    states["q_values"].add_(1.0)  # memory-mapped: written through to the file
    with pytest.raises(ValueError, match="not this run's teacher's"):
        stages.stage_distill(_cfg([*over, f"distill.extra_trajectories=[{forged}]"]), run_dir)
    with pytest.raises(FileNotFoundError, match="no finished trajectory dataset"):
        stages.stage_distill(_cfg([*over, f"distill.extra_trajectories=[{tmp_path}]"]), run_dir)


def test_quantized_distillation_is_recorded_with_the_snn_settings(pipeline_run):
    _, run_dir, *_ = pipeline_run
    over = [*TINY, "distill.init_from=student", "distill.quantized=true"]
    report = stages.stage_distill(_cfg(over), run_dir)
    want = {"timesteps": 4, "first_layer_scale": 7.0, "spike_mode": "multi"}
    assert report["config"]["quantize"] == want
    assert report["lineage"]["stages"][0]["quantized"] == want
    # a CPU without bf16 convolutions refuses bf16 itself first (tests/training/test_precision.py)
    match = "precision='fp32'" if bf16_conv_supported() else "precision=fp32 or precision=auto"
    with pytest.raises(ValueError, match=match):
        stages.stage_distill(_cfg([*over, "distill.precision=bf16"]), run_dir)


def test_a_dataset_collected_differently_is_not_reused(pipeline_run):
    _, run_dir, *_ = pipeline_run
    for override, named in (
        ("collect.num_states=300", "num_states: dataset 200 vs config 300"),
        ("collect.seed=1", "collect.seed=777"),
        ("collect.epsilon=0.1", "epsilon: dataset 0.05 vs config 0.1"),
    ):
        with pytest.raises(ValueError, match="collected with other settings") as err:
            pipeline.stage_convert(_cfg([*TINY, override]), run_dir)
        assert named in str(err.value) and "delete the folder" in str(err.value)


def test_the_held_out_split_is_by_episode_and_recorded(pipeline_run):
    cfg, run_dir, *_ = pipeline_run
    meta = json.loads((run_dir / "trajectories" / "dataset.json").read_text())
    split = meta["split"]
    assert split["by"] == "episode" and split["heldout_fraction"] == 0.2
    train, heldout = stages.load_dataset_split(cfg, run_dir)
    assert len(train) == split["train_states"] and len(heldout) == split["heldout_states"]
    # whole trajectories on one side
    held_eps = set(heldout["episode"].tolist())
    assert held_eps == set(split["heldout_episodes"])
    assert not held_eps & set(train["episode"].tolist())
    assert 0 <= split["heldout_in_train"] <= len(heldout)


def test_a_stage_refuses_another_split_than_the_recorded_one(pipeline_run):
    _, run_dir, *_ = pipeline_run
    for override, named in (
        ("collect.heldout_fraction=0.3", "collect.heldout_fraction=0.2"),
        ("collect.split_seed=5", "collect.split_seed=0"),
        ("collect.dedup=true", "collect.dedup=False"),
    ):
        with pytest.raises(ValueError, match="split with other settings") as err:
            pipeline.stage_convert(_cfg([*TINY, override]), run_dir)
        assert named in str(err.value)


def test_a_dataset_without_a_recorded_split_is_refused(pipeline_run, tmp_path):
    import shutil

    cfg, run_dir, *_ = pipeline_run
    shutil.copytree(run_dir / "trajectories", tmp_path / "trajectories")
    meta_file = tmp_path / "trajectories" / "dataset.json"
    meta = json.loads(meta_file.read_text())
    del meta["split"]  # a collection from before the by-episode split
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="no recorded by-episode split"):
        stages.load_dataset_split(cfg, tmp_path)


def test_the_removed_eval_seed_fails_naming_the_two_streams(pipeline_run):
    _, run_dir, *_ = pipeline_run
    with pytest.raises(ValueError, match="eval.validation_seed.*eval.test_seed"):
        pipeline.stage_evaluate(_cfg([*TINY, "eval.seed=3"]), run_dir, which=("ann",))


def test_output_suffixes_name_the_files(pipeline_run):
    _, run_dir, *_ = pipeline_run
    over = [*TINY, "convert.output_suffix=_k7", "convert.sweep_scales=[7.0]"]
    over += ["convert.sweep_timesteps=[]", "convert.sweep_spike_modes=[multi]"]
    before = (run_dir / "snn.json").read_text()
    pipeline.stage_convert(_cfg(over), run_dir)
    assert (run_dir / "snn_k7.json").exists() and (run_dir / "conversion_k7.md").exists()
    assert (run_dir / "snn.json").read_text() == before  # the deployed SNN is untouched
    pipeline.stage_evaluate(_cfg([*TINY, "eval.output_suffix=_ann"]), run_dir, which=("ann",))
    assert "ann" in json.loads((run_dir / "evaluation_ann.json").read_text())


def test_every_stage_reads_the_validation_selected_weights(pipeline_run, tmp_path):
    import shutil

    _, run_dir, *_ = pipeline_run
    best = run_dir / "policy_best.pt"
    assert best.is_file() and (run_dir / "policy.pt").is_file()  # sdqn-train wrote both
    sha = file_sha256(best)
    distilled = json.loads((run_dir / "distill.json").read_text())
    assert json.dumps(distilled).count(str(best)) >= 1  # the teacher of the student
    assert json.loads((run_dir / "snn.json").read_text())["teacher"] == "policy_best.pt"
    ann = json.loads((run_dir / "evaluation.json").read_text())["ann"]
    assert (ann["checkpoint"], ann["checkpoint_sha256"]) == ("policy_best.pt", sha)
    # source_checkpoint=last: the last weights, recorded as such; shields get a suffix too
    over = [*TINY, "source_checkpoint=last", "eval.output_suffix=_last"]
    data = pipeline.stage_evaluate_shields(_cfg(over), run_dir, which=("ann",), shields=("stay",))
    assert data["results"]["ann"]["stay"]["checkpoint"] == "policy.pt"
    assert (run_dir / "shields_last.json").exists() and (run_dir / "shields_last.md").exists()
    # a run without policy_best.pt and source_checkpoint=best: the error names file and key
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(run_dir / "policy.pt", bare / "policy.pt")
    with pytest.raises(FileNotFoundError, match=r"source_checkpoint=best reads .*policy_best"):
        stages.stage_collect(_cfg([*TINY, "source_checkpoint=best"]), bare)
