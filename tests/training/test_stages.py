"""Stage helpers: loading a saved network for the config it runs under."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl._io import atomic_torch_save
from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.training import CheckpointMismatchError
from sdqn_torchrl.training.stages import load_qnet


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
