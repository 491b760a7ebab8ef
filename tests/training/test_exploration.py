"""BatchedEGreedyModule: torchrl's epsilon-greedy with an O(1)-op annealing step."""

from __future__ import annotations

import pytest
import torch
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule

from sdqn_torchrl.training.exploration import BatchedEGreedyModule


@pytest.mark.parametrize(
    "eps_init,eps_end,steps", [(1.0, 0.05, 10_000), (1.0, 0.05, 200_000), (0.5, 0.01, 333)]
)
def test_batched_step_follows_torchrls_schedule_bit_for_bit(eps_init, eps_end, steps):
    ref = EGreedyModule(
        Categorical(4), eps_init=eps_init, eps_end=eps_end, annealing_num_steps=steps
    )
    fast = BatchedEGreedyModule(
        Categorical(4), eps_init=eps_init, eps_end=eps_end, annealing_num_steps=steps
    )
    frames = 0
    for i in range(120):  # batch sizes as a training run sees them, past the end of annealing
        n = (1, 17, 128, 256)[i % 4]
        ref.step(n)
        fast.step(n)
        frames += n
        assert fast.eps.item() == ref.eps.item(), (frames, fast.eps.item(), ref.eps.item())
    # the linear schedule (up to the fp32 rounding of torchrl's recurrence)
    linear = max(eps_end, eps_init - frames / steps * (eps_init - eps_end))
    assert fast.eps.item() == pytest.approx(linear, abs=1e-3)


def test_batched_step_after_epsilon_was_set_below_the_end_value():
    # guided training sets eps to 0.1 after behaviour cloning; eps_end may be above that
    for module in (
        EGreedyModule(Categorical(4), eps_init=1.0, eps_end=0.2, annealing_num_steps=100),
        BatchedEGreedyModule(Categorical(4), eps_init=1.0, eps_end=0.2, annealing_num_steps=100),
    ):
        module.eps.fill_(0.1)
        module.step(3)
        assert module.eps.item() == pytest.approx(0.2)
    fast = BatchedEGreedyModule(Categorical(4), eps_init=0.3, eps_end=0.3)
    fast.step(5)
    assert fast.eps.item() == pytest.approx(0.3)


def test_checkpoints_load_into_either_class():
    ref = EGreedyModule(Categorical(4), eps_init=1.0, eps_end=0.05, annealing_num_steps=1000)
    ref.step(300)
    fast = BatchedEGreedyModule(
        Categorical(4), eps_init=1.0, eps_end=0.05, annealing_num_steps=1000
    )
    fast.load_state_dict(ref.state_dict())
    assert torch.equal(fast.eps, ref.eps)
    assert list(fast.state_dict()) == list(ref.state_dict())
