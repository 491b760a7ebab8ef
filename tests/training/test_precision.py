"""The precision switch: resolution of ``auto`` and its effect on a DQN update."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from sdqn_torchrl.apps._hydra import is_user_error
from sdqn_torchrl.apps.train import run_training
from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.modules import low_precision
from sdqn_torchrl.modules.low_precision import BF16_OVERRIDE_ENV, _cpu_flags
from sdqn_torchrl.training import precision as precision_mod
from sdqn_torchrl.training.dqn import (
    build_dqn_objective,
    build_qnet,
    build_replay_buffer,
    dqn_update,
    make_qvalue_actor,
)
from sdqn_torchrl.training.precision import (
    check_precision_config,
    precision_dtype,
    resolve_precision,
)


def test_explicit_precisions_are_kept_and_bad_ones_refused(monkeypatch):
    monkeypatch.setenv(BF16_OVERRIDE_ENV, "1")  # a CPU with bf16 convolutions
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="auto, fp32, bf16"):
        resolve_precision("fp16")
    assert precision_dtype("bf16") is torch.bfloat16
    with pytest.raises(ValueError, match="resolved precision"):
        precision_dtype("auto")


@pytest.mark.parametrize(
    "fast, convolutions, expected",
    [(True, "1", "bf16"), (False, "1", "fp32"), (True, "0", "fp32"), (False, "0", "fp32")],
)
def test_auto_follows_the_cpu_flags_and_the_probe(monkeypatch, fast, convolutions, expected):
    monkeypatch.setattr(precision_mod, "cpu_has_fast_bf16", lambda: fast)
    monkeypatch.setenv(BF16_OVERRIDE_ENV, convolutions)
    assert resolve_precision("auto", "cpu") == expected


def test_auto_says_once_in_the_log_that_it_picked_fp32(monkeypatch, caplog):
    monkeypatch.setattr(precision_mod, "cpu_has_fast_bf16", lambda: False)
    precision_mod._log_auto_fp32.cache_clear()
    with caplog.at_level("INFO", logger=precision_mod.__name__):
        for _ in range(3):
            assert resolve_precision("auto", "cpu") == "fp32"
    lines = [r.getMessage() for r in caplog.records if r.name == precision_mod.__name__]
    assert lines == [
        "precision=auto -> fp32 (this CPU has no AMX / AVX-512-BF16: bf16 would be emulated)"
    ]


def test_bf16_on_a_cpu_without_bf16_convolutions_fails_at_config_time(monkeypatch, tmp_path, tiny):
    # simulate the probe's answer on an AVX2-only CPU (no avx_ne_convert, no AVX-512 BW/VL/DQ)
    monkeypatch.setenv(BF16_OVERRIDE_ENV, "0")
    monkeypatch.setattr(low_precision, "_cpu_flags", lambda: frozenset({"fma", "avx", "avx2"}))
    with pytest.raises(ValueError) as err:
        resolve_precision("bf16", "cpu")
    message = str(err.value)
    assert "\n" not in message
    assert "avx_ne_convert or avx512bw + avx512vl + avx512dq" in message
    assert "precision=fp32 or precision=auto" in message
    cfg = tiny()
    cfg.precision = "bf16"
    with pytest.raises(ValueError, match="precision=fp32 or precision=auto") as err:
        run_training(OmegaConf.structured(cfg), tmp_path)
    # the apps print it as one line and exit 2, no traceback (apps/_hydra.py)
    assert is_user_error(err.value)
    assert not (tmp_path / "checkpoints").exists()  # nothing started
    cfg.precision = "auto"
    assert check_precision_config(cfg)["precision"] == "fp32"


def test_the_probe_override_must_be_zero_or_one(monkeypatch):
    monkeypatch.setenv(BF16_OVERRIDE_ENV, "yes")
    with pytest.raises(ValueError, match="'0' or '1'"):
        low_precision.bf16_conv_supported()


def test_the_probe_answers_and_leaves_the_global_rng_alone(monkeypatch):
    monkeypatch.delenv(BF16_OVERRIDE_ENV, raising=False)
    low_precision._probe_bf16_conv.cache_clear()
    torch.manual_seed(3)
    expected = torch.rand(2)
    torch.manual_seed(3)
    answer = low_precision.bf16_conv_supported()
    assert torch.equal(torch.rand(2), expected)
    error = low_precision._probe_bf16_conv()
    assert answer == (error is None)
    if error is not None:  # oneDNN's own words, e.g. on an AVX2-only CPU
        assert "bf16" in error


def test_cpuinfo_flags_are_parsed(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f amx_bf16 amx_tile\nbugs\t: x\n")
    assert {"amx_bf16", "avx512f"} <= _cpu_flags(info)
    assert _cpu_flags(tmp_path / "missing") is None


@pytest.mark.bf16
def test_bf16_dqn_update_keeps_master_weights_optimizer_and_priorities_fp32():
    torch.manual_seed(0)
    cfg = TrainConfig()
    net = build_qnet(cfg, 5, 5, (16, 16)).channels_last_().set_precision("bf16")
    buffer = build_replay_buffer(cfg.algo, "cpu")
    buffer.extend(_replay())
    loss_module, target, optimizer = build_dqn_objective(
        cfg.algo, make_qvalue_actor(net, 5, multi_agent=False)
    )
    before = [p.detach().clone() for p in net.parameters()]
    sample = buffer.sample(64)
    loss_td = dqn_update(sample, cfg.algo, net, loss_module, optimizer, target, buffer)
    assert loss_td["loss"].dtype == torch.float32 and torch.isfinite(loss_td["loss"])
    assert sample["td_error"].dtype == torch.float32
    assert all(p.dtype == torch.float32 for p in net.parameters())
    assert any(not torch.equal(p, b) for p, b in zip(net.parameters(), before))
    state = [s for group in optimizer.state.values() for s in group.values() if s.ndim]
    assert state and all(s.dtype == torch.float32 for s in state)
    # the priorities written back are this sample's fp32 TD errors (last write wins on repeats)
    written = {int(i): float(e) for i, e in zip(sample["index"], sample["td_error"].flatten())}
    sampler = buffer.sampler
    for index, error in written.items():
        expected = (error + sampler._eps) ** sampler._alpha
        assert sampler._sum_tree[index] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("precision", [pytest.param("bf16", marks=pytest.mark.bf16), "fp32"])
def test_train_dqn_records_the_resolved_precision(tmp_path, tiny, precision):
    import json

    from sdqn_torchrl.training import train_dqn

    cfg = tiny()
    cfg.precision = precision
    summary = train_dqn(cfg, tmp_path)
    assert summary["precision"] == precision and summary["updates"] > 0
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["precision"] == precision and config["resolved_precision"] == precision
    weights = torch.load(tmp_path / "policy.pt", weights_only=True)["state_dict"]
    assert all(w.dtype == torch.float32 for w in weights.values())  # master weights stay fp32


def test_train_dqn_refuses_an_unknown_precision(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny()
    cfg.precision = "half"
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16"):
        train_dqn(cfg, tmp_path)


def test_dqn_adam_is_fused_on_cpu_and_steps_like_the_for_loop_adam():
    from sdqn_torchrl.training.dqn import make_adam

    torch.manual_seed(0)
    nets = [torch.nn.Linear(4, 3) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    fused, plain = (
        make_adam(nets[0].parameters(), 1e-2),
        make_adam(nets[1].parameters(), 1e-2, False),
    )
    assert fused.param_groups[0]["fused"] and not plain.param_groups[0]["fused"]
    x = torch.randn(8, 4)
    for _ in range(3):
        for net, opt in zip(nets, (fused, plain)):
            opt.zero_grad()
            net(x).square().sum().backward()
            opt.step()
    for a, b in zip(nets[0].parameters(), nets[1].parameters()):
        assert torch.allclose(a, b, atol=1e-6)


def _replay(n: int = 256, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.rand(n, 5, 16, 16, generator=g) < 0.05,
            "action": torch.randint(5, (n,), generator=g),
            ("next", "observation"): torch.rand(n, 5, 16, 16, generator=g) < 0.05,
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )


def _update_pair(cfg):
    # the same network, replay and sample order in fp32 and in the fast (bf16) path
    setups = []
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        net = build_qnet(cfg, 5, 5, (16, 16)).channels_last_().set_precision(precision)
        buffer = build_replay_buffer(cfg.algo, "cpu")
        buffer.extend(_replay())
        setups.append(
            (net, buffer, *build_dqn_objective(cfg.algo, make_qvalue_actor(net, 5, False)))
        )
    return setups


@pytest.mark.bf16
def test_bf16_update_computes_the_fp32_loss_and_td_errors_and_still_trains():
    cfg = TrainConfig()
    cfg.algo.prioritized = False  # the same uniform sample for both paths
    cfg.algo.lr = 1e-4
    (n32, b32, l32, t32, o32), (n16, b16, l16, t16, o16) = _update_pair(cfg)
    sample = b32.sample(64)
    first = None
    for step in range(60):
        s32, s16 = sample.clone(), sample.clone()
        loss32 = dqn_update(s32, cfg.algo, n32, l32, o32, t32, b32)["loss"]
        loss16 = dqn_update(s16, cfg.algo, n16, l16, o16, t16, b16)["loss"]
        if step == 0:
            # same weights: the bf16 loss and TD errors are the fp32 ones to bf16 rounding
            first = float(loss32.detach())
            assert float(loss16.detach()) == pytest.approx(first, rel=0.05)
            err32, err16 = s32["td_error"], s16["td_error"]
            assert err16.dtype == torch.float32
            scale = float(err32.abs().max())
            assert torch.allclose(err16, err32, rtol=0.05, atol=0.02 * scale)
    # both fit the fixed sample (the target network is held: hard update every 1000 steps),
    # and the bf16 run follows the fp32 one step by step
    last32, last16 = float(loss32.detach()), float(loss16.detach())
    assert last32 < 0.75 * first and last16 < 0.75 * first
    assert last16 == pytest.approx(last32, rel=0.05)
