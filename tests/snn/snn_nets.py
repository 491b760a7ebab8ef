"""Small builders shared by the SNN tests: exact (dyadic) weights, binary states, a tiny network."""

from __future__ import annotations

import torch
from torch import nn


def dyadic_(net: nn.Module, bits: int = 6) -> nn.Module:
    """Round weights to multiples of 2^-bits: with binary inputs every sum is then exact in fp32,
    so simulations that add in different orders or batch sizes agree bit for bit."""
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.round(p * 2**bits) / 2**bits)
    return net


def binary_states(n: int, shape=(5, 16, 16), density: float = 0.08, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    return torch.rand((n, *shape), generator=generator) < density


def tiny_net(seed: int = 0) -> nn.Sequential:
    """2x4x4 input -> conv, ReLU, avg-pool, 1x1 conv, ReLU, flatten, linear: 3 actions."""
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(2, 3, 3, padding=1, bias=False),
        nn.ReLU(),
        nn.AvgPool2d(2),
        nn.Conv2d(3, 4, 1, bias=False),
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(16, 3, bias=False),
    )
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randint(-6, 9, p.shape) / 8.0)  # dyadic: exact arithmetic
    return net
