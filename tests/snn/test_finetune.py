"""SNN-aware fine-tuning: train the student's weights through its converted SNN."""

from __future__ import annotations

import copy

import pytest
import torch

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, spiking_finetune
from sdqn_torchrl.training.distill import bias_free_copy
from tests.training.test_distill import GRID, biased_teacher, sparse_states

SETTINGS = dict(timesteps=4, first_layer_scale=7.0, spike_mode="multi", readout="spikes")


def snn_agreement(student, states, labels) -> float:
    snn = SpikingQNet.from_ann(student, **SETTINGS)  # exactly as sdqn-convert converts it
    return float((snn(states).argmax(-1) == labels).float().mean())


@pytest.fixture(scope="module")
def problem():
    states = sparse_states(128)
    teacher = biased_teacher(states)
    with torch.no_grad():
        labels = teacher(states.float()).argmax(-1)
    return states, labels, bias_free_copy(teacher)


def test_raises_snn_agreement_and_writes_weights_back(problem):
    states, labels, student = problem
    student = copy.deepcopy(student)
    before = snn_agreement(student, states, labels)
    tuned, report = spiking_finetune(
        student,
        states,
        labels,
        epochs=4,
        batch_size=32,
        lr=1e-3,
        holdout_fraction=0.0,
        progress=False,
        **SETTINGS,
    )
    assert isinstance(tuned, PaperQNet) and not tuned.training
    assert all(m.bias is None for m in tuned.modules() if hasattr(m, "weight"))
    assert report["initial_agreement"] == pytest.approx(before)
    assert report["final_agreement"] > before + 0.1
    # the student's weights are the trained SNN's (first layer / k): converting it again gives
    # the SNN the report measured, so every later stage sees the fine-tuned network
    assert snn_agreement(tuned, states, labels) == pytest.approx(report["final_agreement"])
    assert report["best_epoch"] >= 1 and len(report["history"]) == 4


def test_zero_epochs_keeps_the_student(problem):
    states, labels, student = problem
    student = copy.deepcopy(student)
    weights = copy.deepcopy(student.state_dict())
    tuned, report = spiking_finetune(student, states, labels, epochs=0, progress=False)
    assert report["history"] == [] and report["best_epoch"] == 0
    for key, value in tuned.state_dict().items():
        assert torch.allclose(value, weights[key], rtol=1e-6, atol=0)


def test_deterministic_with_seed(problem):
    states, labels, student = problem
    runs = [
        spiking_finetune(
            copy.deepcopy(student),
            states[:64],
            labels[:64],
            epochs=1,
            batch_size=16,
            seed=2,
            progress=False,
        )
        for _ in range(2)
    ]
    (s1, r1), (s2, r2) = runs
    assert r1["history"][0]["train_loss"] == r2["history"][0]["train_loss"]
    for key, value in s1.state_dict().items():
        assert torch.equal(value, s2.state_dict()[key])


def test_bad_inputs_fail_clearly(problem):
    states, labels, student = problem
    with pytest.raises(ValueError, match="bias-free"):
        spiking_finetune(PaperQNet(5, 5, grid_shape=GRID), states, labels, progress=False)
    with pytest.raises(ValueError, match="labels for"):
        spiking_finetune(copy.deepcopy(student), states, labels[:10], progress=False)
    with pytest.raises(ValueError, match="epochs"):
        spiking_finetune(copy.deepcopy(student), states, labels, epochs=-1, progress=False)


def test_each_epoch_is_logged(problem, caplog):
    states, labels, student = problem
    name = "sdqn_torchrl.snn.finetune"
    with caplog.at_level("INFO", logger=name):
        spiking_finetune(copy.deepcopy(student), states[:32], labels[:32], epochs=1, progress=False)
    lines = [r.getMessage() for r in caplog.records if r.name == name]
    assert len(lines) == 1 and lines[0].startswith("snn-finetune epoch 1/1")


def test_holds_out_whole_episodes(problem):
    states, labels, student = problem
    episodes = torch.arange(16).repeat_interleave(8)  # 128 states
    kwargs = dict(epochs=1, holdout_fraction=0.25, progress=False, **SETTINGS)
    _, report = spiking_finetune(
        copy.deepcopy(student), states, labels, holdout_groups=episodes, **kwargs
    )
    assert report["num_heldout"] == 32 and report["config"]["holdout_by"] == "group"
    with pytest.raises(ValueError, match="holdout_groups has 3 ids for 128 states"):
        spiking_finetune(
            copy.deepcopy(student), states, labels, holdout_groups=torch.arange(3), **kwargs
        )
