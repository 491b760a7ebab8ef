"""Hard-label distillation into a bias-free student (paper Fig. 3)."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from sdqn_torchrl.modules.qnet import PaperQNet
from sdqn_torchrl.snn import SpikingQNet, spike_count_logits
from sdqn_torchrl.training import distill
from sdqn_torchrl.training.distill import bias_free_copy, holdout_split

GRID = (8, 8)  # the paper's network on a small grid keeps the tests fast


def sparse_states(n: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand((n, 5, *GRID), generator=generator) < 0.15


def biased_teacher(states: torch.Tensor, seed: int = 0) -> PaperQNet:
    """A random Q-network whose greedy action depends on the state, with biases that matter.

    The last layer is made orthogonal to the mean penultimate feature (otherwise one action wins
    everywhere) and rescaled to unit Q spread; then biases are drawn, so the bias-free student
    starts out disagreeing on many states.
    """
    torch.manual_seed(seed)
    teacher = PaperQNet(5, 5, grid_shape=GRID)
    x = states.float()
    with torch.no_grad():
        mean_feature = teacher.net[:-2](x).flatten(1).mean(0)
        weight = teacher.net[-2].weight.view(5, -1)
        weight -= torch.outer(weight @ mean_feature, mean_feature) / mean_feature.dot(mean_feature)
        weight /= teacher(x).std(0).mean()
        convs = [m for m in teacher.modules() if isinstance(m, nn.Conv2d)]
        for conv in convs[:-1]:
            conv.bias.normal_(0.0, 0.01)
        convs[-1].bias.normal_(0.0, 0.5)
    return teacher.eval()


def test_distillation_raises_agreement():
    states = sparse_states(400)
    teacher = biased_teacher(states)
    before = copy.deepcopy(teacher.state_dict())
    student, report = distill(
        teacher, states, epochs=8, batch_size=32, lr=3e-4, holdout_fraction=0.25, progress=False
    )
    for key, value in teacher.state_dict().items():  # the teacher is frozen and untouched
        assert torch.equal(value, before[key])
    assert report["num_train"] == 300 and report["num_heldout"] == 100
    assert len(report["history"]) == 8
    losses = [h["train_loss"] for h in report["history"]]
    assert losses[-1] < losses[0]
    # held-out agreement rises well above the bias-free copy's and above always-the-majority
    labels = teacher(states.float()).argmax(-1)
    majority = labels.bincount().max().item() / labels.numel()
    assert report["initial_agreement"] < 0.5
    assert report["final_agreement"] > report["initial_agreement"] + 0.3
    assert report["final_agreement"] > majority
    # the returned student is the best epoch's, and it is what the report says
    held = student(states.float()).argmax(-1) == labels
    assert held.float().mean() > 0.8


def test_student_is_bias_free_paper_qnet_and_converts():
    states = sparse_states(64)
    teacher = biased_teacher(states)
    student, _ = distill(teacher, states, epochs=1, batch_size=16, progress=False)
    assert isinstance(student, PaperQNet) and student.architecture()["bias"] is False
    assert all(m.bias is None for m in student.modules() if isinstance(m, nn.Conv2d))
    assert not student.training
    with pytest.raises(ValueError, match="biases"):
        SpikingQNet.from_ann(teacher)
    snn = SpikingQNet.from_ann(student, first_layer_scale=7.0)  # no drop_bias needed
    assert snn(states[:3]).shape == (3, 5)


def test_bias_free_copy_starts_from_teacher_weights():
    teacher = biased_teacher(sparse_states(32))
    student = bias_free_copy(teacher)
    weights = dict(teacher.named_parameters())
    names = [name for name, _ in student.named_parameters()]
    assert names == [name for name in weights if name.endswith("weight")]
    for name, p in student.named_parameters():
        assert torch.equal(p, weights[name])
    assert teacher.net[0].bias is not None  # copied, not modified
    assert all(p.requires_grad for p in student.parameters())


def test_deterministic_with_seed():
    states = sparse_states(96)
    teacher = biased_teacher(states)
    runs = [
        distill(teacher, states, epochs=2, batch_size=16, lr=1e-3, seed=3, progress=False)
        for _ in range(2)
    ]
    (s1, r1), (s2, r2) = runs
    strip = [{k: v for k, v in h.items() if k != "seconds"} for h in r1["history"]]
    assert strip == [{k: v for k, v in h.items() if k != "seconds"} for h in r2["history"]]
    for key, value in s1.state_dict().items():
        assert torch.equal(value, s2.state_dict()[key])
    _, r3 = distill(teacher, states, epochs=2, batch_size=16, lr=1e-3, seed=4, progress=False)
    assert r3["history"] != r1["history"]


def test_given_q_values_tensordict_and_agent_dims():
    states = sparse_states(60)
    teacher = biased_teacher(states)
    with torch.no_grad():
        q = teacher(states.float())
    kwargs = dict(epochs=1, batch_size=16, seed=1, progress=False)
    _, computed = distill(teacher, states, **kwargs)
    _, given = distill(teacher, states, teacher_q=q, **kwargs)
    assert computed["history"][0]["train_loss"] == pytest.approx(given["history"][0]["train_loss"])
    # multi-agent layout [N, A, C, H, W] from a tensordict, with stored Q-values
    td = TensorDict(
        {
            ("agents", "observation"): states.reshape(20, 3, 5, *GRID),
            ("agents", "action_value"): q.reshape(20, 3, 5),
        },
        batch_size=[20],
    )
    _, from_td = distill(
        teacher, td, key=("agents", "observation"), q_key=("agents", "action_value"), **kwargs
    )
    assert from_td["num_train"] + from_td["num_heldout"] == 60
    assert from_td["label_counts"] == q.argmax(-1).bincount(minlength=5).tolist()


def test_no_holdout_reports_train_agreement():
    states = sparse_states(32)
    _, report = distill(
        biased_teacher(states), states, epochs=1, holdout_fraction=0.0, progress=False
    )
    assert report["num_heldout"] == 0 and report["agreement_on"] == "train"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"epochs": 0}, "epochs"),
        ({"batch_size": 0}, "batch_size"),
        ({"holdout_fraction": 1.0}, "holdout_fraction"),
        ({"lr": 0.0}, "lr"),
        ({"teacher_q": torch.zeros(5, 5)}, "rows"),
    ],
)
def test_bad_arguments(kwargs, match):
    states = sparse_states(16)
    with pytest.raises(ValueError, match=match):
        distill(biased_teacher(states), states, progress=False, **kwargs)


def test_cosine_schedule_and_bad_schedule():
    states = sparse_states(64)
    teacher = biased_teacher(states)
    kwargs = dict(epochs=2, batch_size=16, lr=1e-3, seed=0, progress=False)
    _, constant = distill(teacher, states, **kwargs)
    _, cosine = distill(teacher, states, lr_schedule="cosine", **kwargs)
    assert cosine["config"]["lr_schedule"] == "cosine"
    # same first steps at the same lr, then smaller steps: the epochs' losses differ
    assert cosine["history"][1]["train_loss"] != constant["history"][1]["train_loss"]
    with pytest.raises(ValueError, match="lr_schedule must be"):
        distill(teacher, states, lr_schedule="step", **kwargs)


def test_each_epoch_is_logged(caplog):
    # with progress=false (long background runs) the run's log still shows every epoch
    states = sparse_states(32)
    with caplog.at_level("INFO", logger="sdqn_torchrl.training.distill"):
        distill(biased_teacher(states), states, epochs=2, batch_size=16, progress=False)
    lines = [r.getMessage() for r in caplog.records if r.name == "sdqn_torchrl.training.distill"]
    assert [line.split(":")[0] for line in lines] == ["distill epoch 1/2", "distill epoch 2/2"]
    assert "held-out agreement" in lines[0]


@pytest.mark.bf16
def test_bf16_precision_trains_and_keeps_fp32_weights():
    # bf16 autocast is the fast path on AMX CPUs; the student it returns is an fp32 network
    # (the conversion runs in fp32) and it still learns the teacher's labels
    states = sparse_states(128)
    teacher = biased_teacher(states)
    kwargs = dict(epochs=3, batch_size=16, lr=1e-3, seed=0, progress=False)
    student, report = distill(teacher, states, precision="bf16", **kwargs)
    assert report["config"]["precision"] == "bf16"
    assert all(p.dtype == torch.float32 for p in student.parameters())
    assert all(p.is_contiguous() for p in student.parameters())  # the layout it came in
    assert report["final_agreement"] >= report["initial_agreement"]
    _, fp32 = distill(teacher, states, **kwargs)
    # a different arithmetic: the training losses are not bit-identical to fp32's
    assert report["history"][0]["train_loss"] != fp32["history"][0]["train_loss"]
    with pytest.raises(ValueError, match="precision must be"):
        distill(teacher, states, precision="fp16", **kwargs)


def test_holdout_split_by_group_keeps_whole_groups_apart():
    from sdqn_torchrl.training.distill import holdout_split

    groups = torch.arange(20).repeat_interleave(torch.arange(1, 21))  # 20 episodes, 210 states
    train, held, n_held = holdout_split(210, 0.1, torch.Generator().manual_seed(0), groups=groups)
    train_groups, held_groups = set(groups[train].tolist()), set(groups[held].tolist())
    assert train_groups.isdisjoint(held_groups) and len(held_groups) == 2  # 10% of 20 episodes
    assert n_held == held.numel() and train.numel() + n_held == 210
    assert sorted(torch.cat([train, held]).tolist()) == list(range(210))  # a partition
    # at least one group held out and one left to train on
    _, held, _ = holdout_split(210, 0.001, torch.Generator().manual_seed(0), groups=groups)
    assert len(set(groups[held].tolist())) == 1
    two = torch.tensor([5, 5, 9])
    train, held, _ = holdout_split(3, 0.9, torch.Generator().manual_seed(0), groups=two)
    assert set(two[train].tolist()) and set(two[held].tolist())
    with pytest.raises(ValueError, match="at least 2 groups"):
        holdout_split(3, 0.1, torch.Generator(), groups=torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="one per state"):
        holdout_split(3, 0.1, torch.Generator(), groups=torch.arange(4))


def test_distill_holds_out_whole_episodes():
    states = sparse_states(120)
    episodes = torch.arange(12).repeat_interleave(10)
    teacher = biased_teacher(states)
    kwargs = dict(epochs=1, batch_size=32, holdout_fraction=0.25, progress=False)
    _, report = distill(teacher, states, holdout_groups=episodes, **kwargs)
    assert report["config"]["holdout_by"] == "group"
    assert report["num_heldout"] == 30  # 3 of the 12 episodes, whole
    _, by_state = distill(teacher, states, **kwargs)
    assert by_state["config"]["holdout_by"] == "state"
    with pytest.raises(ValueError, match="holdout_groups has 10 ids for 120 states"):
        distill(teacher, states, holdout_groups=torch.arange(10), **kwargs)


def test_spike_count_logits_is_the_snn_on_a_constant_current():
    # one layer + readout: the SNN's first IF layer sees the same current every step, so its
    # counts are exactly floor(T * k * W x); the proxy must agree with the real SNN there
    net = nn.Sequential(nn.Conv2d(5, 3, kernel_size=8, bias=False), nn.Flatten())
    with torch.no_grad():
        net[0].weight.uniform_(-0.2, 0.2)
    x = sparse_states(64).float()
    snn = SpikingQNet.from_ann(net, timesteps=4, first_layer_scale=7.0, engine="sinabs")
    proxy = spike_count_logits(net, x, 4, 7.0)
    assert torch.equal(proxy, snn(x) * 4)
    single = spike_count_logits(net, x, 4, 7.0, spike_mode="single")
    assert single.max() <= 4 and torch.equal(single, proxy.clamp(max=4))
    # the gradient passes at the readout, also where an action's count is 0
    x.requires_grad_(False)
    out = spike_count_logits(net, x, 4, 7.0)
    out[:, 0].sum().backward()
    assert net[0].weight.grad.abs().sum() > 0


def test_quantized_distillation_keeps_best_on_the_snn_agreement():
    states = sparse_states(256)
    teacher = biased_teacher(states)
    quantize = {"timesteps": 4, "first_layer_scale": 7.0, "spike_mode": "multi"}
    student, report = distill(
        teacher, states, epochs=2, batch_size=32, lr=1e-3, quantize=quantize, progress=False
    )
    assert report["config"]["quantize"] == quantize
    # the reported agreement is the converted SNN's, on the held-out states
    generator = torch.Generator().manual_seed(0)
    _, held, _ = holdout_split(256, 0.1, generator)
    snn = SpikingQNet.from_ann(student, timesteps=4, first_layer_scale=7.0)
    labels = teacher(states[held].float()).argmax(-1)
    agreement = float((snn(states[held]).argmax(-1) == labels).float().mean())
    assert report["final_agreement"] == pytest.approx(agreement)
    with pytest.raises(ValueError, match="precision='fp32'"):
        distill(teacher, states, epochs=1, quantize=quantize, precision="bf16")
