"""Trained policy files: which one a stage reads, and loading it for the config it runs under."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl._io import atomic_torch_save
from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.training import CheckpointMismatchError
from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path


def _saved_16x16(tmp_path):
    torch.manual_seed(0)
    net = PaperQNet(5, 5, (16, 16))
    path = tmp_path / "policy.pt"
    atomic_torch_save({"state_dict": net.state_dict(), "architecture": net.architecture()}, path)
    return net, path


def test_a_network_of_another_grid_is_refused_unless_transferred(tmp_path):
    net, path = _saved_16x16(tmp_path)
    cfg = TrainConfig()
    cfg.env.num_actions = 5
    cfg.env.layout = "large"  # 32x32
    with pytest.raises(CheckpointMismatchError, match="model.grid_transfer=true"):
        load_qnet(cfg, path)
    cfg.model.grid_transfer = True
    moved = load_qnet(cfg, path)
    assert moved.grid_shape == (32, 32)
    # the same weights (none depends on the grid); on a 32x32 map the last pooling is 8x8
    assert all(
        torch.equal(a, b) for a, b in zip(net.state_dict().values(), moved.state_dict().values())
    )
    obs = torch.rand(3, 5, 32, 32) < 0.05
    assert moved(obs).shape == (3, 5)
    # on its own grid nothing changes, with or without the switch
    cfg.env.layout = "paper"
    x = torch.rand(2, 5, 16, 16) < 0.05
    assert torch.equal(load_qnet(cfg, path)(x), net.eval()(x))


def _save(path, seed):
    torch.manual_seed(seed)
    net = PaperQNet(5, 5, (16, 16))
    atomic_torch_save({"state_dict": net.state_dict(), "architecture": net.architecture()}, path)
    return net


def _same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def _stage_cfg(choice=None):
    cfg = TrainConfig()
    cfg.env.num_actions = 5
    if choice is not None:
        cfg.source_checkpoint = choice
    return cfg


def test_stages_read_the_validation_selected_weights_by_default(tmp_path):
    last = _save(tmp_path / "policy.pt", 0)
    best = _save(tmp_path / "policy_best.pt", 1)
    assert TrainConfig().source_checkpoint == "auto"
    assert trained_ann_path(_stage_cfg(), tmp_path).name == "policy_best.pt"
    assert _same(load_qnet(_stage_cfg(), trained_ann_path(_stage_cfg(), tmp_path)), best)
    assert _same(
        load_qnet(_stage_cfg("best"), trained_ann_path(_stage_cfg("best"), tmp_path)), best
    )
    assert _same(
        load_qnet(_stage_cfg("last"), trained_ann_path(_stage_cfg("last"), tmp_path)), last
    )
    assert not _same(best, last)


def test_a_run_with_only_policy_pt_reads_it_unless_best_is_demanded(tmp_path):
    # archived results folders: policy.pt links to (or is a copy of) the selected weights
    only = _save(tmp_path / "policy.pt", 0)
    assert trained_ann_path(_stage_cfg(), tmp_path).name == "policy.pt"
    assert _same(load_qnet(_stage_cfg(), trained_ann_path(_stage_cfg(), tmp_path)), only)
    with pytest.raises(FileNotFoundError, match=r"source_checkpoint=best reads .*policy_best\.pt"):
        trained_ann_path(_stage_cfg("best"), tmp_path)
    (tmp_path / "policy.pt").rename(tmp_path / "policy_best.pt")
    with pytest.raises(FileNotFoundError, match=r"source_checkpoint=last reads .*policy\.pt'"):
        trained_ann_path(_stage_cfg("last"), tmp_path)
    (tmp_path / "policy_best.pt").unlink()
    with pytest.raises(FileNotFoundError, match=r"policy\.pt' does not exist: run the stage"):
        trained_ann_path(_stage_cfg(), tmp_path)
    with pytest.raises(ValueError, match="source_checkpoint must be 'auto', 'best' or 'last'"):
        trained_ann_path(_stage_cfg("newest"), tmp_path)


def test_init_from_errors_name_the_key(tmp_path):
    from sdqn_torchrl.training import load_policy_weights

    net = PaperQNet(5, 5, (16, 16))
    with pytest.raises(FileNotFoundError, match=r"algo.init_from=.*nowhere\.pt' does not exist"):
        load_policy_weights(tmp_path / "nowhere.pt", net)
    _save(tmp_path / "policy.pt", 0)
    wider = PaperQNet(9, 5, (16, 16))  # the 9-plane fleet network
    with pytest.raises(CheckpointMismatchError, match=r"algo.init_from: .*in_channels: file 5"):
        load_policy_weights(tmp_path / "policy.pt", wider)
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointMismatchError, match="not a policy file"):
        load_policy_weights(tmp_path / "other.pt", net)
    # a run directory: its validation-selected weights, as the stages read them
    best = _save(tmp_path / "policy_best.pt", 1)
    assert load_policy_weights(tmp_path, net).name == "policy_best.pt" and _same(net, best)


def test_load_qnet_checks_the_file_against_the_configured_network(tmp_path):
    from sdqn_torchrl.modules import DuelingQNet

    cfg = _stage_cfg()
    with pytest.raises(FileNotFoundError, match=r"policy\.pt' does not exist: run the stage"):
        load_qnet(cfg, tmp_path / "policy.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointMismatchError, match="not a policy file"):
        load_qnet(cfg, tmp_path / "other.pt")
    # one check for both loaders: what differs between the file and the configured network
    dueling = DuelingQNet(5, 5, (16, 16))
    path = tmp_path / "dueling.pt"
    atomic_torch_save(
        {"state_dict": dueling.state_dict(), "architecture": dueling.architecture()}, path
    )
    with pytest.raises(
        CheckpointMismatchError, match="class: file 'DuelingQNet' vs network 'PaperQNet'"
    ):
        load_qnet(cfg, path)
    cfg.env.num_actions = 4
    with pytest.raises(CheckpointMismatchError, match="num_actions: file 5 vs network 4"):
        load_qnet(cfg, _saved_16x16(tmp_path)[1])
    # a bias-free student loads under the teacher's model.bias=true: its own class and bias
    cfg.env.num_actions = 5
    student = PaperQNet(5, 5, (16, 16), bias=False)
    atomic_torch_save(
        {"state_dict": student.state_dict(), "architecture": student.architecture()},
        tmp_path / "student.pt",
    )
    assert cfg.model.bias and not load_qnet(cfg, tmp_path / "student.pt").bias
