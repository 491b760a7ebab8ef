"""The ``collector`` group: torchrl's single, multi-process and distributed collectors."""

from __future__ import annotations

import socket

import pytest
import torch
from torchrl.modules import EGreedyModule

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.training.collectors import (
    make_collector,
    policy_weights,
    push_weights,
    worker_seeds,
)
from sdqn_torchrl.training.dqn import build_qnet, make_qvalue_actor, train_dqn
from sdqn_torchrl.training.env_factory import make_env, observation_channels
from sdqn_torchrl.training.guided import ExpertLabeller
from sdqn_torchrl.training.inference import InferencePolicy


def _free_port() -> int:
    # rank 0 listens on the port and its TCP store on the next one
    for _ in range(20):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port
    raise RuntimeError("no free pair of loopback ports")


def _policy(cfg, env, *extra, precision="fp32"):
    net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, (16, 16))
    # contiguous weights: gloo sends only contiguous tensors (train_dqn does the same)
    net.channels_last_(weights=False).set_precision(precision)
    egreedy = EGreedyModule(
        env.full_action_spec_unbatched, eps_init=1.0, eps_end=1.0, action_key=("agents", "action")
    )
    actor = make_qvalue_actor(net, cfg.env.num_actions)
    return net, egreedy, InferencePolicy(actor, egreedy, *extra)


def _always(net, action: int) -> None:
    """Make ``net`` prefer ``action`` everywhere (last layer: zero weights, a one-hot bias)."""
    last = net.net[-2]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[action] = 10.0


def _start_states(cfg, seeds):
    states = []
    for seed in seeds:
        td = make_env(cfg, cfg.env.num_envs, seed=seed).reset()
        states.append(torch.cat([td["agents", "position"], td["agents", "target"]], -1))
    return states


def test_distributed_collector_over_loopback_uses_both_workers_and_pushes_weights(tiny):
    """collector=distributed, 2 local worker processes (gloo over 127.0.0.1)."""
    cfg = tiny()
    cfg.env.num_envs, cfg.algo.frames_per_batch = 2, 32  # 16 frames from each worker
    cfg.collector.name, cfg.collector.num_workers = "distributed", 2
    cfg.collector.launcher, cfg.collector.tcp_port = "mp", _free_port()
    torch.manual_seed(0)
    env = make_env(cfg, 2, seed=0)
    net, egreedy, policy = _policy(cfg, env)
    collector = make_collector(cfg, policy, seed=100)
    try:
        starts = _start_states(cfg, worker_seeds(100, 2))
        assert not torch.equal(starts[0], starts[1])  # the workers run different jobs
        it = iter(collector)
        batch = next(it)
        assert batch.shape == (2, 2, 8)  # workers x a worker's envs x steps
        state = torch.cat([batch["agents", "position"], batch["agents", "target"]], -1)
        for worker in range(2):  # each worker's frames start at its own jobs' first state
            assert torch.equal(state[worker, :, 0], starts[worker]), worker
        # greedy and "always action 2" on the learner: the workers take them before they
        # collect the next batch
        _always(net, 2)
        egreedy.eps.fill_(0.0)
        push_weights(collector)
        for _ in range(2):
            actions = next(it)["agents", "action"]
            assert bool((actions == 2).all()), actions
    finally:
        collector.shutdown()


@pytest.mark.parametrize(
    "kind, precision",
    [
        ("multi_sync", "fp32"),
        ("multi_async", "fp32"),
        # the workers run the network at the precision the learner resolved
        pytest.param("multi_async", "bf16", marks=pytest.mark.bf16),
    ],
)
def test_multiprocess_collectors_follow_the_learners_weights_and_epsilon(kind, precision, tiny):
    cfg = tiny()
    cfg.env.num_envs, cfg.algo.frames_per_batch = 2, 16
    cfg.collector.name, cfg.collector.num_workers = kind, 2 if kind == "multi_sync" else 1
    env = make_env(cfg, 2, seed=0)
    # guided training: the planner's labeller is part of the policy, so it runs in the workers
    labeller = ExpertLabeller(env.base_env.layout)
    net, egreedy, policy = _policy(cfg, env, labeller, precision=precision)
    collector = make_collector(cfg, policy, seed=5)
    try:
        it = iter(collector)
        first = next(it)
        assert first.numel() == 16
        expected = labeller(first.exclude(("agents", "expert_action"), ("agents", "expert_moves")))
        for key in (("agents", "expert_action"), ("agents", "expert_moves")):
            assert torch.equal(first[key], expected[key])
        _always(net, 1)
        egreedy.eps.fill_(0.0)
        # the weights extracted at each push, or the live tensors gathered once (train_dqn)
        push_weights(collector, policy_weights(policy) if kind == "multi_async" else None)
        batches = [next(it) for _ in range(3)]
        assert all(b.numel() == 16 for b in batches)
        assert bool((batches[-1]["agents", "action"] == 1).all())
    finally:
        collector.shutdown()


def test_multi_sync_refuses_a_batch_it_cannot_split(tiny):
    cfg = tiny()
    cfg.env.num_envs, cfg.algo.frames_per_batch = 4, 12
    cfg.collector.name, cfg.collector.num_workers = "multi_sync", 2
    with pytest.raises(ValueError, match="multiple of 8"):
        make_collector(cfg, None, seed=0)


def test_push_every_must_be_positive(tiny):
    cfg = tiny()
    cfg.collector.name, cfg.collector.push_every = "multi_async", 0
    with pytest.raises(ValueError, match="collector.push_every must be >= 1"):
        make_collector(cfg, None, seed=0)


@pytest.mark.parametrize("every,pushes", [(1, 4), (2, 2), (3, 1)])
def test_train_dqn_pushes_the_weights_after_every_push_every_batches(
    every, pushes, tmp_path, tiny, monkeypatch
):
    import sdqn_torchrl.training.dqn as dqn

    calls = []
    monkeypatch.setattr(dqn, "push_weights", lambda collector, weights=None: calls.append(1))
    cfg = tiny()
    cfg.collector.push_every = every
    dqn.train_dqn(cfg, tmp_path)  # 256 frames = 4 batches of 64
    assert len(calls) == pushes


def test_unknown_collector_is_a_clear_error():
    cfg = TrainConfig()
    cfg.collector.name = "ray"
    with pytest.raises(ValueError, match="collector.name must be one of"):
        make_collector(cfg, None, seed=0)


def test_train_dqn_with_multi_async_trains_and_resumes(tmp_path, tiny):
    def config(frames, resume=None):
        cfg = tiny()
        cfg.collector.name = "multi_async"
        cfg.algo.total_frames = frames
        cfg.eval.every_frames = 96
        cfg.threads = 1
        cfg.resume = None if resume is None else str(resume)
        return cfg

    first = train_dqn(config(128), tmp_path)
    assert (first["frames"], first["updates"]) == (128, 2)
    second = train_dqn(config(256, resume=tmp_path), tmp_path)
    # counters, epsilon (the learner's frame counter) and the evaluation schedule continue
    assert (second["frames"], second["updates"]) == (256, 4)
    assert second["epsilon"] < first["epsilon"] < 1.0
    rows = (tmp_path / "eval.csv").read_text().strip().splitlines()[1:]
    # the interrupted run's final evaluation (128) is kept, as with the in-process collector
    assert [int(r.split(",")[0]) for r in rows] == [64, 128, 192, 256]


@pytest.mark.slow
def test_train_dqn_with_distributed_collectors_resumes(tmp_path, tiny):
    def config(frames, resume=None):
        cfg = tiny()
        cfg.collector.name, cfg.collector.num_workers = "distributed", 2
        cfg.collector.tcp_port = _free_port()
        cfg.algo.total_frames = frames
        cfg.threads = 1
        cfg.resume = None if resume is None else str(resume)
        return cfg

    first = train_dqn(config(128), tmp_path)
    assert first["frames"] == 128
    second = train_dqn(config(256, resume=tmp_path), tmp_path)
    assert second["frames"] == 256 and second["updates"] > first["updates"]
