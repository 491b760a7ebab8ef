"""Job-seed streams: validation decides, test reports, and the two never share a job."""

from __future__ import annotations

import pytest
import torch

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.streams import STREAMS, eval_stream, job_orders, stream_seed
from sdqn_torchrl.training.env_factory import make_eval_env


def test_streams_have_distinct_env_seeds_even_with_equal_base_seeds():
    seeds = {stream: stream_seed(stream, 7) for stream in STREAMS}
    assert len(set(seeds.values())) == len(STREAMS)
    assert all(0 <= s < 2**63 for s in seeds.values())
    assert stream_seed("test", 7) == stream_seed("test", 7) != stream_seed("test", 8)
    with pytest.raises(ValueError, match="stream must be one of"):
        stream_seed("tset", 0)


def test_validation_and_test_jobs_are_disjoint_and_sized_by_their_keys():
    cfg = TrainConfig()
    cfg.eval.validation_seed = cfg.eval.test_seed = 3  # equal base seeds: still two job sets
    cfg.eval.jobs, cfg.eval.test_jobs = 5, 8
    val, test = make_eval_env(cfg), make_eval_env(cfg, stream="test")
    assert val.job_stream == ("validation", eval_stream(cfg, "validation")[0])
    assert test.job_stream == ("test", eval_stream(cfg, "test")[0])
    val.set_seed(val.job_stream[1])
    test.set_seed(test.job_stream[1])
    val.reset()
    test.reset()
    a, b = job_orders(val), job_orders(test)
    assert a.shape[0] == 5 and b.shape[0] == 8
    assert not (a.unsqueeze(1) == b.unsqueeze(0)).all(-1).any()  # no job in both
    # a stream replays its own jobs
    again = make_eval_env(cfg, stream="test")
    again.set_seed(again.job_stream[1])
    again.reset()
    assert torch.equal(job_orders(again), b)


def test_the_removed_eval_seed_is_a_clear_error():
    cfg = TrainConfig()
    cfg.eval.seed = 12_345
    with pytest.raises(ValueError, match="eval.validation_seed=.*eval.test_seed="):
        make_eval_env(cfg)
