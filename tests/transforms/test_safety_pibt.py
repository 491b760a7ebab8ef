"""SafetyFilter(fallback="pibt"): the CS-PIBT shield behind a policy's action values."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from sdqn_torchrl.envs import PHASE_IDLE, RMFSEnv
from sdqn_torchrl.evaluation import evaluate_policy
from sdqn_torchrl.modules.pibt import PIBTPolicy
from sdqn_torchrl.transforms import SafetyFilter

_UNREACHABLE = 1 << 30


class DistanceValues(torch.nn.Module):
    """Action values = minus the distance-to-go after each move (the planner's own order)."""

    def __init__(self, layout):
        super().__init__()
        self.width = layout.shape[1]
        height, width = layout.shape
        self.fields = torch.stack(
            [layout.distance_fields(loaded=f).flatten(1) for f in (False, True)]
        )
        self.deltas = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])
        self.shape = (height, width)

    def forward(self, td):
        pos, target = td["agents", "position"], td["agents", "target"]
        loaded = td["agents", "loaded"].squeeze(-1).long()
        nxt = pos.unsqueeze(-2) + self.deltas
        height, width = self.shape
        nxt_r, nxt_c = nxt[..., 0].clamp(0, height - 1), nxt[..., 1].clamp(0, width - 1)
        t = (target[..., 0] * width + target[..., 1]).unsqueeze(-1).expand_as(nxt_r)
        dist = self.fields[loaded.unsqueeze(-1).expand_as(nxt_r), t, nxt_r * width + nxt_c]
        values = -dist.float()
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


class RandomValues(torch.nn.Module):
    def __init__(self, seed):
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        values = torch.rand(td["agents", "position"].shape[:-1] + (5,), generator=self.gen)
        td["agents", "action_value"] = values
        td["agents", "action"] = values.argmax(-1)
        return td


def test_distance_preferences_reproduce_pibt_policy_exactly():
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[4], seed=0),
        SafetyFilter(fallback="pibt", pibt_seed=5, executed_action_key=("agents", "executed")),
    )
    values = DistanceValues(env.base_env.layout)
    planner = PIBTPolicy(env.base_env.layout, seed=5)
    td = env.reset()
    for _ in range(150):
        td = values(td)
        expected = planner(td.clone())["agents", "action"]
        td = env.step(td)
        assert torch.equal(td["next", "agents", "executed"], expected)
        assert not bool(td["next", "agents", "collision"].any())
        td = td["next"]


def test_random_preferences_with_age_fallback_finish_fresh_8_agv_jobs():
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[3], seed=0, max_steps=6000),
        SafetyFilter(fallback="pibt", pibt_age_fallback=25, pibt_seed=0),
    )
    metrics = evaluate_policy(env, RandomValues(0), seed=123, detect_cycles=False)
    assert all(metrics.finished), metrics.summary()
    assert sum(metrics.collisions) == 0
    # the shield overrode the random network often (it is random), and counted it
    assert min(metrics.safety_overrides) > 0


def test_shield_never_strands_and_counts_overrides_against_the_best_legal_action():
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=8, batch_size=[16], seed=2),
        SafetyFilter(fallback="pibt", pibt_age_fallback=25),
    )
    layout = env.base_env.layout
    width = layout.shape[1]
    fields = torch.stack([layout.distance_fields(loaded=f).flatten(1) for f in (False, True)])
    policy = RandomValues(1)
    td = env.reset()
    for _ in range(150):
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        assert not bool(nxt["agents", "collision"].any())
        pos, target = nxt["agents", "position"], nxt["agents", "target"]
        loaded = nxt["agents", "loaded"].squeeze(-1).long()
        dist = fields[
            loaded, target[..., 0] * width + target[..., 1], pos[..., 0] * width + pos[..., 1]
        ]
        assert bool((dist < _UNREACHABLE).all())
        # an override flag is exactly "executed != best legal", for busy agents
        best = torch.where(td["agents", "action_mask"], td["agents", "action_value"], -1.0)
        moved = nxt["agents", "position"] - td["agents", "position"]
        deltas = torch.tensor([[-1, 0], [0, 1], [1, 0], [0, -1], [0, 0]])
        executed = (moved.unsqueeze(-2) == deltas).all(-1).float().argmax(-1)
        busy = td["agents", "phase"].squeeze(-1) != PHASE_IDLE
        flag = nxt["agents", "safety_override"].squeeze(-1)
        assert torch.equal(flag, (executed != best.argmax(-1)) & busy)
        td = nxt


def test_pibt_fallback_without_values_follows_the_chosen_action_and_stop_stays_default():
    assert SafetyFilter().fallback == "stay"
    env = TransformedEnv(
        RMFSEnv("paper", num_agvs=4, batch_size=[2], seed=0),
        SafetyFilter(fallback="pibt", executed_action_key=("agents", "executed")),
    )
    td = env.reset()
    td["agents", "action"] = torch.full((2, 4), 4)  # everybody stays: a free choice is kept
    td = env.step(td)
    assert (td["next", "agents", "executed"] == 4).all()
    with pytest.raises(ValueError, match="pibt_age_fallback"):
        SafetyFilter(fallback="pibt", pibt_age_fallback=-1)
    with pytest.raises(ValueError, match="unknown pibt_keys"):
        SafetyFilter(fallback="pibt", pibt_keys={"tgt": "x"})


def test_eval_config_builds_the_shield():
    from sdqn_torchrl.config import TrainConfig
    from sdqn_torchrl.training.env_factory import make_eval_env

    cfg = TrainConfig()
    cfg.env.num_agvs, cfg.eval.jobs = 4, 2
    cfg.eval.safety_filter, cfg.eval.safety_fallback, cfg.eval.pibt_age_fallback = True, "pibt", 25
    env = make_eval_env(cfg)
    shield = [t for t in env.transform if isinstance(t, SafetyFilter)][0]
    assert shield.fallback == "pibt" and shield.pibt_age_fallback == 25
    td = env.rollout(20, RandomValues(0), break_when_any_done=False)
    assert not bool(td["next", "agents", "collision"].any())
