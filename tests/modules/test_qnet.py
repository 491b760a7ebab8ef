"""PaperQNet (Table I), its initialisation and the dueling baseline."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from sdqn_torchrl.modules.qnet import DuelingQNet, PaperQNet

# Table I: feature shape after each of the nine layers (conv + ReLU, + AvgPool on 3, 5, 7)
TABLE_I = [
    (32, 16, 16),
    (32, 16, 16),
    (32, 8, 8),
    (64, 8, 8),
    (32, 4, 4),
    (128, 4, 4),
    (32, 1, 1),
    (512, 1, 1),
]


def observations(n: int, seed: int = 0, grid: int = 16) -> torch.Tensor:
    """Planes like the env's: three one-hot cells (position, last position, target), a constant
    loaded plane and a pod map with 100 of 256 cells set."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.zeros(n, 5, grid, grid)
    rows = torch.arange(n)
    for plane in range(3):
        cell = torch.randint(0, grid * grid, (n,), generator=generator)
        x[rows, plane, cell // grid, cell % grid] = 1.0
    x[:, 3] = (torch.rand(n, 1, 1, generator=generator) < 0.5).float()
    x[:, 4] = (torch.rand(n, grid, grid, generator=generator) < 100 / 256).float()
    return x


def layer_outputs(net: PaperQNet, x: torch.Tensor) -> tuple[list[tuple[int, ...]], tuple[int, ...]]:
    """Feature shapes at the end of each Table I layer (before the next convolution)."""
    shapes, h = [], x
    modules = list(net.net)
    for i, module in enumerate(modules):
        h = module(h)
        nxt = modules[i + 1] if i + 1 < len(modules) else None
        if isinstance(module, (nn.ReLU, nn.AvgPool2d)) and not isinstance(nxt, nn.AvgPool2d):
            shapes.append(tuple(h.shape[1:]))
    return shapes, tuple(h.shape[1:])


@pytest.mark.parametrize("num_actions", [4, 5])
def test_table_one_shapes(num_actions):
    net = PaperQNet(5, num_actions)
    shapes, out = layer_outputs(net, torch.zeros(2, 5, 16, 16))
    assert shapes == TABLE_I
    assert out == (num_actions,)  # layer 9: a 1x1 conv to num_actions x 1 x 1, flattened
    convs = [m for m in net.net if isinstance(m, nn.Conv2d)]
    assert [m.kernel_size for m in convs] == [(3, 3)] * 7 + [(1, 1)] * 2
    assert sum(isinstance(m, nn.AvgPool2d) for m in net.net) == 3


@pytest.mark.parametrize("num_actions", [4, 5])
def test_leading_dims_and_dtypes(num_actions):
    net = PaperQNet(5, num_actions)
    assert net(torch.zeros(3, 2, 5, 16, 16)).shape == (3, 2, num_actions)
    assert net(torch.zeros(5, 16, 16, dtype=torch.bool)).shape == (num_actions,)
    assert PaperQNet(5, num_actions, grid_shape=(8, 12))(torch.zeros(4, 5, 8, 12)).shape == (
        4,
        num_actions,
    )


def test_bias_flag_and_architecture():
    net = PaperQNet(5, 5, bias=False)
    assert all(m.bias is None for m in net.modules() if isinstance(m, nn.Conv2d))
    assert net.architecture() == {
        "class": "PaperQNet",
        "in_channels": 5,
        "num_actions": 5,
        "grid_shape": [16, 16],
        "bias": False,
    }
    biased = PaperQNet(5, 5)
    assert all(
        float(m.bias.detach().abs().max()) == 0
        for m in biased.modules()
        if isinstance(m, nn.Conv2d)
    )


def test_bad_arguments():
    with pytest.raises(ValueError, match="multiples of 4"):
        PaperQNet(5, 5, grid_shape=(10, 16))
    with pytest.raises(ValueError, match="init"):
        PaperQNet(5, 5, init="xavier")
    with pytest.raises(ValueError, match="num_actions"):
        PaperQNet(5, 0)
    with pytest.raises(ValueError, match=r"\[\.\.\., 5, H, W\]"):
        PaperQNet(5, 5)(torch.zeros(2, 4, 16, 16))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_init_trap(seed):
    """Sparse binary planes + three average poolings: with PyTorch's default init the output
    barely depends on the input (the biases dominate), so DQN locks onto one action. Kaiming
    init (the default here) keeps the input-dependent part large."""
    x = observations(128, seed=seed)

    def input_dependence(init: str) -> float:
        torch.manual_seed(seed)
        with torch.no_grad():
            q = PaperQNet(5, 5, init=init)(x)
        return float(q.std(0).mean() / q.abs().mean())  # spread across states, relative

    kaiming, default = input_dependence("kaiming"), input_dependence("default")
    assert kaiming > 0.05  # measured 0.13-0.54 over 10 seeds
    assert default < 0.01  # measured 1e-4-1.5e-3
    assert kaiming > 20 * default


def test_kaiming_greedy_actions_vary():
    torch.manual_seed(0)
    with torch.no_grad():
        actions = PaperQNet(5, 5)(observations(256)).argmax(-1)
    assert actions.unique().numel() >= 2


def test_dueling_shapes_and_aggregation():
    net = DuelingQNet(5, 4)
    x = observations(6)
    q = net(x.reshape(2, 3, 5, 16, 16))
    assert q.shape == (2, 3, 4)
    with torch.no_grad():
        features = net.net(x)
        value = net.value(features).flatten(1)
    # mean-subtracted advantages: the mean Q over actions is the state value
    assert torch.allclose(q.reshape(6, 4).mean(-1, keepdim=True), value, atol=1e-5)
    assert DuelingQNet(5, 5, bias=False)(x).shape == (6, 5)


@pytest.mark.bf16
@pytest.mark.parametrize("cls", [PaperQNet, DuelingQNet])
def test_bf16_precision_keeps_fp32_weights_outputs_and_grads(cls):
    torch.manual_seed(0)
    net = cls(5, 5).channels_last_()
    x = observations(32).bool()
    ref = net(x).detach()
    net.set_precision("bf16")
    assert net.precision == "bf16"
    q = net(x)
    # the convolutions ran in bf16 (different values), the result is handed out as fp32
    assert q.dtype == torch.float32 and not torch.equal(q, ref)
    assert torch.allclose(q, ref, rtol=0.05, atol=0.05 * float(ref.abs().max()))
    q.sum().backward()
    assert all(p.dtype == torch.float32 and p.grad.dtype == torch.float32 for p in net.parameters())
    # the state dict carries no precision: a fresh network from it computes in fp32
    fresh = cls(5, 5).channels_last_()
    fresh.load_state_dict(net.state_dict())
    assert fresh.precision == "fp32" and torch.equal(fresh(x).detach(), ref)
    assert torch.equal(net.set_precision("fp32")(x).detach(), ref)


def test_set_precision_refuses_unresolved_or_unknown_values():
    with pytest.raises(ValueError, match="resolve 'auto'"):
        PaperQNet(5, 5).set_precision("auto")
    with pytest.raises(ValueError, match="'fp32' or 'bf16'"):
        PaperQNet(5, 5).set_precision("fp16")


def test_set_precision_bf16_on_a_cpu_without_bf16_convolutions_is_a_clear_error(monkeypatch):
    from sdqn_torchrl.modules.low_precision import BF16_OVERRIDE_ENV

    monkeypatch.setenv(BF16_OVERRIDE_ENV, "0")  # what the probe answers on an AVX2-only CPU
    net = PaperQNet(5, 5)
    with pytest.raises(ValueError, match="precision=fp32 or precision=auto"):
        net.set_precision("bf16")
    assert net.precision == "fp32"  # left as it was


@pytest.mark.bf16
def test_bool_planes_are_converted_once_into_the_compute_layout():
    net = PaperQNet(5, 5).channels_last_().set_precision("bf16")
    flat, lead = net._flatten_input(torch.zeros(3, 2, 5, 16, 16, dtype=torch.bool))
    assert lead == (3, 2) and flat.dtype == torch.bfloat16
    assert flat.is_contiguous(memory_format=torch.channels_last)
    plain, _ = PaperQNet(5, 5)._flatten_input(torch.zeros(4, 5, 16, 16, dtype=torch.bool))
    assert plain.dtype == torch.float32 and plain.is_contiguous()


@pytest.mark.bf16
@pytest.mark.parametrize("cls", [PaperQNet, DuelingQNet])
@pytest.mark.parametrize("channels_last", [True, False])
def test_bf16_forward_and_grads_match_torch_autocast(cls, channels_last):
    # the lean bf16 path (explicit weight casts, fused conv+ReLU) computes what autocast does
    torch.manual_seed(0)
    net = cls(5, 5)
    if channels_last:
        net.channels_last_()
    x = observations(16).bool()
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    with torch.autocast("cpu", dtype=torch.bfloat16):
        flat = x.to(torch.bfloat16).contiguous(memory_format=fmt)
        features = net.net(flat)
        if cls is PaperQNet:
            ref = features.float()
        else:
            value = net.value(features).flatten(1).float()
            advantage = net.advantage(features).flatten(1).float()
            ref = value + advantage - advantage.mean(-1, keepdim=True)
    ref.square().sum().backward()
    ref_grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    q = net.set_precision("bf16")(x)
    assert torch.allclose(q, ref, atol=1e-5, rtol=1e-3)
    q.square().sum().backward()
    for grad, expected in zip((p.grad for p in net.parameters()), ref_grads):
        assert grad.dtype == torch.float32
        assert torch.allclose(grad, expected, atol=1e-4, rtol=1e-2)
    with torch.inference_mode():  # the collection policy's path: fused, no autograd
        assert torch.allclose(net(x), q.detach(), atol=1e-6)


@pytest.mark.bf16
def test_bf16_path_without_the_fused_op_gives_the_same_network(monkeypatch):
    import sdqn_torchrl.modules.low_precision as low_precision

    torch.manual_seed(0)
    net = PaperQNet(5, 5).channels_last_().set_precision("bf16")
    x = observations(8).bool()
    q = net(x)
    q.sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    monkeypatch.setattr(
        low_precision, "_FUSED", None
    )  # a torch build without oneDNN's pointwise conv
    plain = net(x)
    plain.sum().backward()
    assert torch.allclose(plain, q, atol=1e-6)
    assert all(torch.allclose(p.grad, g, atol=1e-5) for p, g in zip(net.parameters(), grads))
