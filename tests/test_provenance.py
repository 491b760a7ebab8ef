"""sdqn_torchrl.provenance: the archive command and the results-tree checker on small trees."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sdqn_torchrl._io import file_sha256
from sdqn_torchrl.provenance import (
    ARCHIVE_NAME,
    archive_files,
    check_doc_links,
    check_results,
    command_outputs,
    forget_archived,
    verify_archive,
)

ROOT = Path(__file__).resolve().parents[1]


def _run_dir(tmp_path: Path) -> Path:
    run = tmp_path / "runs" / "r1"
    (run / "export").mkdir(parents=True)
    (run / ".hydra").mkdir()
    (run / "eval.csv").write_text("frames,completion_degree\n128,0.0\n2048,1.0\n")
    (run / "export" / "speck_report.md").write_text("# Speck: PASS\n")
    (run / "config.json").write_text(json.dumps({"seed": 3, "env": {"num_agvs": 2}}))
    (run / ".hydra" / "overrides.yaml").write_text("- experiment=guided_2agv\n- seed=3\n")
    return run


# ------------------------------------------------------------------ archive


def test_archive_keeps_names_and_records_provenance(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "results" / "x"
    record = archive_files(run, out, ["eval.csv", "export/speck_report.md"], command="cmd line")
    assert (out / "eval.csv").read_bytes() == (run / "eval.csv").read_bytes()
    assert (out / "export" / "speck_report.md").read_bytes() == (
        run / "export" / "speck_report.md"
    ).read_bytes()
    on_disk = json.loads((out / ARCHIVE_NAME).read_text())
    assert on_disk == record
    entry = on_disk["files"]["export/speck_report.md"]
    assert entry["sha256"] == file_sha256(run / "export" / "speck_report.md")
    assert entry["source"] == str(run.resolve()) and entry["command"] == "cmd line"
    meta = on_disk["sources"][str(run.resolve())]
    assert meta["config"]["seed"] == 3
    assert meta["overrides"] == ["experiment=guided_2agv", "seed=3"]
    # a second archive into the same folder keeps the first one's records
    archive_files(run, out, ["config.json"], command="second")
    assert set(json.loads((out / ARCHIVE_NAME).read_text())["files"]) == {
        "config.json",
        "eval.csv",
        "export/speck_report.md",
    }


def test_archive_errors_name_the_problem(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError, match="is not a directory"):
        archive_files(tmp_path / "nope", out, ["eval.csv"])
    with pytest.raises(
        FileNotFoundError, match=r"not in source=.*policy\.pt.*it holds: .*eval\.csv"
    ):
        archive_files(run, out, ["eval.csv", "policy.pt"])
    assert not out.exists()  # nothing half-archived
    with pytest.raises(ValueError, match="relative to source"):
        archive_files(run, out, ["../r1/eval.csv"])
    with pytest.raises(ValueError, match="is a directory"):
        archive_files(run, out, ["export"])
    with pytest.raises(ValueError, match="is empty"):
        archive_files(run, out, [])


def test_archive_never_silently_replaces_a_result(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "out"
    archive_files(run, out, ["eval.csv"])
    archive_files(run, out, ["eval.csv"])  # same bytes: fine
    (run / "eval.csv").write_text("frames,completion_degree\n128,0.5\n")
    with pytest.raises(ValueError, match="other bytes"):
        archive_files(run, out, ["eval.csv"])
    archive_files(run, out, ["eval.csv"], overwrite=True)
    assert (out / "eval.csv").read_bytes() == (run / "eval.csv").read_bytes()
    assert verify_archive(out) == []


def test_verify_archive_detects_an_edit(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "out"
    archive_files(run, out, ["eval.csv"])
    (out / "eval.csv").write_text("frames,completion_degree\n128,1.0\n")  # a hand edit
    assert "edited after archiving" in " ".join(verify_archive(out))


def test_forget_archived_drops_records_not_files(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "out"
    archive_files(run, out, ["eval.csv", "config.json"])
    record = forget_archived(out, ["eval.csv"])
    assert set(record["files"]) == {"config.json"} and (out / "eval.csv").is_file()
    with pytest.raises(ValueError, match="not recorded"):
        forget_archived(out, ["eval.csv"])
    forget_archived(out, ["config.json"])
    assert not (out / ARCHIVE_NAME).exists()
    with pytest.raises(FileNotFoundError, match="nothing was archived"):
        forget_archived(out, ["config.json"])


def test_archive_app_writes_and_fails_cleanly(tmp_path):
    run = _run_dir(tmp_path)
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "sdqn_torchrl.apps.archive", f"source={run}", f"out={out}"]

    def archive(files: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [*cmd, f"files={files}"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        )

    ok = archive("[eval.csv,export/speck_report.md]")
    assert ok.returncode == 0, ok.stderr
    record = json.loads((out / ARCHIVE_NAME).read_text())
    assert record["files"]["eval.csv"]["command"].startswith(
        "python -m sdqn_torchrl.apps.archive source="
    )
    assert not list(tmp_path.glob("*.log"))  # no Hydra log file in the current directory
    bad = archive("[missing.csv]")
    assert bad.returncode == 2
    assert "sdqn-archive: error: not in source=" in bad.stderr and "missing.csv" in bad.stderr
    assert "Traceback" not in bad.stderr


# ------------------------------------------------------------------ where commands write


@pytest.mark.parametrize(
    "command, expected",
    [
        ("sdqn-train experiment=x hydra.run.dir=runs/a", "runs/a/eval.csv"),
        ("OMP_NUM_THREADS=1 nice -n 10 sdqn-train resume=results/t/a", "results/t/a/eval.csv"),
        ("sdqn-distill source=results/f", "results/f/trajectories/dataset.json"),
        ("sdqn-eval source=results/f eval.output_suffix=_snn", "results/f/evaluation_snn.json"),
        ("sdqn-eval source=results/f eval.shields=[pibt,stay]", "results/f/shields.md"),
        ("sdqn-export source=results/f", "results/f/export/speck_report.md"),
        ("sdqn-rollout rollout.out=results/r/a", "results/r/a.png"),
        ("sdqn-compare <a> <b> --out results/t/cl", "results/t/cl.md"),
        ("sdqn-report", "results/paper/README.md"),
        ("results/fleet_stages.sh 8 results/f 54321 env.num_envs=4", "results/f/shields.json"),
        ("python benchmarks/bench_env.py", "results/bench_env.md"),  # the script's default
        ("python benchmarks/planner_job.py --out results/p.md", "results/p.csv"),
        (  # an --out-<what> option writes as well as the default --out
            "python benchmarks/bench_training.py --collector single --out-collectors results/t/c.md",
            "results/t/c.md",
        ),
    ],
)
def test_command_outputs(command, expected):
    patterns, problem = command_outputs(command, ROOT)
    assert problem is None
    import fnmatch

    assert any(fnmatch.fnmatch(expected, p) for p in patterns), patterns


@pytest.mark.parametrize(
    "command, problem",
    [
        ("sdqn-train experiment=quickstart", "hydra.run.dir="),
        ("sdqn-eval source=<run> policy=snn", "placeholder"),
        ("sdqn-convert $COMMON", "shell variable"),
        ("python benchmarks/not_there.py --out results/x.md", "not in the repository"),
    ],
)
def test_command_outputs_rejects_unusable_commands(command, problem):
    assert problem in command_outputs(command, ROOT)[1]


# ------------------------------------------------------------------ the checker


def _tree(tmp_path: Path, manifest: str) -> Path:
    results = tmp_path / "results"
    (results / "f").mkdir(parents=True)
    (results / "MANIFEST.yaml").write_text("docs: []\n")
    (results / "f" / "README.md").write_text("# f\n")
    (results / "f" / "conversion.md").write_text("| k | cr |\n")
    (results / "f" / "train_eval.csv").write_text("frames\n1\n")
    (results / "f" / "MANIFEST.yaml").write_text(manifest)
    return results


def test_checker_flags_a_renamed_copy(tmp_path):
    # what results/fleet_8agv held on main: `cp runs/x/eval.csv results/f/train_eval.csv`,
    # honestly listed with the training command
    results = _tree(
        tmp_path,
        "commands:\n"
        "  - run: sdqn-convert experiment=x source=results/f\n"
        "    writes: [conversion.md]\n"
        "  - run: sdqn-train experiment=x hydra.run.dir=runs/x\n"
        "    writes: [train_eval.csv]\n",
    )
    problems = check_results(results, tmp_path)
    assert len(problems) == 1, problems
    assert "results/f/train_eval.csv" in problems[0] and "runs/x/eval.csv" in problems[0]


def test_checker_flags_an_unlisted_file_and_a_missing_one(tmp_path):
    results = _tree(
        tmp_path,
        "commands:\n"
        "  - run: sdqn-convert experiment=x source=results/f\n"
        "    writes: [conversion.md, snn.json]\n",
    )
    problems = "\n".join(check_results(results, tmp_path))
    assert "results/f/train_eval.csv: no command accounts for it" in problems
    assert "results/f/snn.json" in problems and "missing" in problems


def test_checker_accepts_archived_files_and_catches_their_edits(tmp_path):
    results = _tree(
        tmp_path,
        "commands:\n"
        "  - run: sdqn-convert experiment=x source=results/f\n"
        "    writes: [conversion.md]\n",
    )
    (results / "f" / "train_eval.csv").unlink()
    run = _run_dir(tmp_path)
    archive_files(run, results / "f" / "train", ["eval.csv"])
    assert check_results(results, tmp_path) == []
    (results / "f" / "train" / "eval.csv").write_text("edited\n")
    assert "edited after archiving" in " ".join(check_results(results, tmp_path))


def test_checker_rejects_unknown_manifest_keys_and_data_as_docs(tmp_path):
    results = _tree(tmp_path, "docs: [train_eval.csv]\ncommand: []\n")
    problems = "\n".join(check_results(results, tmp_path))
    assert "unknown key(s) ['command']" in problems
    assert "train_eval.csv: docs are .md files" in problems


def test_check_doc_links(tmp_path):
    (tmp_path / "results" / "a").mkdir(parents=True)
    (tmp_path / "results" / "a" / "x.csv").write_text("")
    doc = tmp_path / "README.md"
    doc.write_text(
        "see `results/a/x.csv`, `results/a/gone.json`, [x](results/a/x.csv), "
        "[y](results/a/y.png), `results/<run>/eval.csv`\n"
    )
    problems = check_doc_links([doc], tmp_path)
    assert len(problems) == 2
    assert "results/a/gone.json" in problems[0] and "results/a/y.png" in problems[1]
