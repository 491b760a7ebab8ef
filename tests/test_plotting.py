"""compare_runs / sdqn-compare: the curves and table of several runs."""

from __future__ import annotations

import pytest

from sdqn_torchrl.apps.compare import main as compare_main
from sdqn_torchrl.plotting import compare_runs, find_runs, load_train_scalar


def write_run(path, rows, reward=None):
    path.mkdir(parents=True)
    header = "frames,updates,wall_clock,completion_degree,legs_completed,action_length\n"
    (path / "eval.csv").write_text(header + "".join(",".join(map(str, r)) + "\n" for r in rows))
    if reward is not None:
        scalars = path / "logs" / "exp" / "scalars" / "train"
        scalars.mkdir(parents=True)
        (scalars / "reward.csv").write_text("".join(f"{f},{v}\n" for f, v in reward))


def test_table_reports_last_and_best_rows(tmp_path):
    write_run(tmp_path / "a", [(0, 0, 1, 0.0, 2, "nan"), (100, 5, 9, 0.5, 160, 3600.0)])
    write_run(tmp_path / "b", [(0, 0, 1, 0.2, 7, "nan"), (100, 5, 8, 0.1, 40, "nan")])
    table = compare_runs([tmp_path / "a", tmp_path / "b"], ["A", "B"]).splitlines()
    assert table[2] == "| A | 100 | 5 | 9 | 0.500 | 0.500 | 160.0 | 3600.0 | - |"
    assert table[3] == "| B | 100 | 5 | 8 | 0.200 | 0.100 | 40.0 | - | - |"
    cut = compare_runs([tmp_path / "a"], ["A"], max_frames=50).splitlines()
    assert cut[2] == "| A | 0 | 0 | 1 | 0.000 | 0.000 | 2.0 | - | - |"


def test_sweep_directory_plot_and_cli(tmp_path):
    sweep = tmp_path / "multirun"
    write_run(sweep / "0_collision.limit=1", [(0, 0, 1, 0.0, 0, "nan")], reward=[(64, -0.3)])
    write_run(sweep / "1_collision.limit=40", [(0, 0, 1, 0.0, 3, "nan")], reward=[(64, -0.1)])
    runs = find_runs([sweep])
    assert [r.name for r in runs] == ["0_collision.limit=1", "1_collision.limit=40"]
    assert load_train_scalar(runs[1], "reward") == [(64.0, -0.1)]
    out = tmp_path / "results" / "cl"
    table = compare_main([str(sweep), "--out", str(out)])
    assert (out.with_suffix(".png")).stat().st_size > 1000
    assert out.with_suffix(".md").read_text() == table
    with pytest.raises(FileNotFoundError, match="holds no eval.csv"):
        find_runs([tmp_path / "results"])
    with pytest.raises(ValueError, match="1 labels for 2 runs"):
        compare_runs(runs, ["only one"])
