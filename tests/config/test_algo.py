"""Per-algorithm schemas on the Python side: a key of another algorithm is refused by name."""

from __future__ import annotations

import dataclasses

import pytest

from sdqn_torchrl.config import (
    ALGO_SCHEMAS,
    A2CConfig,
    DDQNConfig,
    GuidedDDQNConfig,
    PPOConfig,
    TrainConfig,
    check_algo,
)


def test_a_key_of_another_algorithm_names_the_algorithm_that_has_it():
    cfg = TrainConfig()
    cfg.algo.buffer_size = 10  # DDQN's own key
    with pytest.raises(AttributeError, match=r"algo.clip_epsilon is not a key of DDQNConfig"):
        cfg.algo.clip_epsilon = 0.1
    with pytest.raises(AttributeError, match=r"gae_lambda.*algo=ppo / algo=a2c"):
        cfg.algo.gae_lambda = 0.9
    with pytest.raises(AttributeError, match=r"minibatch_size is not a key of A2CConfig.*algo=ppo"):
        A2CConfig().minibatch_size = 32
    with pytest.raises(AttributeError, match="no algorithm has it"):
        PPOConfig().demo_batch_fraction = 0.25  # removed: it was never read


def test_name_stays_within_its_schema():
    algo = DDQNConfig()
    algo.name = "dueling_dqn"  # the same trainer with DuelingQNet
    with pytest.raises(
        ValueError, match=r"algo.name='ppo' is not a DDQNConfig name.*PPOConfig\(\)"
    ):
        algo.name = "ppo"
    assert TrainConfig(algo=PPOConfig(total_frames=32)).algo.name == "ppo"


def test_schemas_share_only_the_common_keys():
    keys = {n: {f.name for f in dataclasses.fields(s)} for n, s in ALGO_SCHEMAS.items()}
    assert "margin" in keys["ddqn_guided"] and "margin" not in keys["ddqn"] | keys["ppo"]
    assert "clip_epsilon" in keys["ppo"] and "clip_epsilon" not in keys["a2c"]
    assert keys["dueling_dqn"] == keys["ddqn"]
    assert not any("demo_batch_fraction" in k for k in keys.values())


def test_guidance_needs_its_schema():
    check_algo(GuidedDDQNConfig())
    with pytest.raises(ValueError, match="use algo=ddqn_guided"):
        check_algo(DDQNConfig(guided=True))
