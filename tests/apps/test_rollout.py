"""sdqn-rollout: every policy kind, with and without the safety filter, any fleet size."""

from __future__ import annotations

import json
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir
from PIL import Image

from sdqn_torchrl.apps._hydra import CONFIG_PATH
from sdqn_torchrl.apps.rollout import run_rollout
from sdqn_torchrl.envs.render import write_mp4
from sdqn_torchrl.modules import PaperQNet


def _cfg(overrides):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose(config_name="config", overrides=[*overrides, "progress=false"])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory as the pipeline leaves it: policy.pt, student.pt and snn.json."""
    path = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    for name in ("policy.pt", "student.pt"):
        net = PaperQNet(5, 5, (16, 16), bias=False)
        torch.save(
            {"state_dict": net.state_dict(), "architecture": net.architecture()}, path / name
        )
    settings = {"source": "student.pt", "timesteps": 2, "first_layer_scale": 7.0}
    settings |= {"spike_mode": "multi", "readout": "spikes"}
    (path / "snn.json").write_text(json.dumps(settings))
    return path


def test_planner_rollout_writes_a_readable_gif_and_png(tmp_path):
    cfg = _cfg(["policy=planner", "rollout.steps=6", f"rollout.out={tmp_path}/planner"])
    result = run_rollout(cfg, tmp_path)
    assert result["steps"] == 6 and result["frames"] == 7 and result["collisions"] == 0
    gif = Image.open(result["files"]["gif"])
    assert gif.n_frames == 7 and min(gif.size) >= 512
    png = Image.open(result["files"]["png"])
    assert png.size == gif.size
    assert result["files"]["mp4"].startswith("skipped") or result["files"]["mp4"].endswith(".mp4")


@pytest.mark.parametrize("policy", ["ann", "student", "snn"])
def test_network_policies_of_a_run_drive_a_fleet(run_dir, policy):
    cfg = _cfg(
        [
            f"source={run_dir}",
            f"policy={policy}",
            "env.num_agvs=8",
            "rollout.steps=8",
            "rollout.every=4",
            "rollout.safety_filter=true",
            "eval.safety_fallback=best_safe",
        ]
    )
    result = run_rollout(cfg, run_dir)
    # frames: the initial state, every 4th step, the last one
    assert result["frames"] == 3 and result["collisions"] == 0  # the filter prevents them
    assert "safety filter (best_safe)" in result["policy"] and "8 AGVs" in result["policy"]
    assert result["files"]["gif"] == str(run_dir / f"rollout_{policy}.gif")


def test_without_the_filter_random_networks_collide_and_nothing_is_overridden(run_dir):
    cfg = _cfg(
        [f"source={run_dir}", "policy=ann", "env.num_agvs=8", "rollout.steps=30"]
        + ["rollout.safety_filter=false", f"rollout.out={run_dir}/nofilter"]
    )
    result = run_rollout(cfg, run_dir)
    assert result["collisions"] > 0 and result["safety_overrides"] == 0
    assert "safety filter" not in result["policy"]


def test_the_filter_counts_overrides_of_a_colliding_policy(run_dir):
    cfg = _cfg(
        [f"source={run_dir}", "policy=ann", "env.num_agvs=8", "rollout.steps=30"]
        + ["rollout.safety_filter=true", f"rollout.out={run_dir}/filter"]
    )
    result = run_rollout(cfg, run_dir)
    assert result["collisions"] == 0 and result["safety_overrides"] > 0


def test_clear_errors(run_dir, tmp_path):
    with pytest.raises(ValueError, match="needs source="):
        run_rollout(_cfg(["policy=snn"]), tmp_path)
    from sdqn_torchrl.training import CheckpointMismatchError

    # a network of another grid: refused when it is loaded, naming the opt-in transfer
    with pytest.raises(CheckpointMismatchError, match="16x16 grid.*model.grid_transfer=true"):
        run_rollout(_cfg([f"source={run_dir}", "policy=ann", "env.layout=large"]), tmp_path)
    with pytest.raises(ValueError, match="planner must be one of"):
        run_rollout(_cfg(["policy=planner", "planner=astar"]), tmp_path)
    with pytest.raises(ValueError, match="policy must be one of"):
        run_rollout(_cfg(["policy=teacher"]), tmp_path)


def test_mp4_is_skipped_without_the_ffmpeg_plugin(monkeypatch, tmp_path):
    frame = torch.zeros(8, 8, 3, dtype=torch.uint8).numpy()
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    assert write_mp4([frame], tmp_path / "x.mp4") is None
    assert not (tmp_path / "x.mp4").exists()


def test_mp4_is_written_with_the_ffmpeg_plugin(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    frames = [torch.full((9, 11, 3), i * 20, dtype=torch.uint8).numpy() for i in range(5)]
    assert write_mp4(frames, tmp_path / "x.mp4").stat().st_size > 0
