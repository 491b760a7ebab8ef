"""Running any spiking network on states: per-action values summed over a decision's T steps.

A decision presents the binary state at each of the T time steps (the planes are already spikes)
and reads the values as the output summed over time (spike counts for a spiking readout). These
functions run any sinabs network (a ``SpikingQNet``'s, a chip-discretised copy, a network read
back from NIR) the same way, which is how the export code compares them.
"""

from __future__ import annotations

import sinabs
import torch
from torch import nn

from sdqn_torchrl.snn.sequence import infer_num_timesteps, module_device

__all__ = ["run_frames", "spiking_q_values"]


def run_frames(module: nn.Module, frames: torch.Tensor) -> torch.Tensor:
    """One forward pass of fresh states over ``(B*T, C, H, W)`` frames; ``(B*T, A)`` output.

    Neuron states are reset before and after (``sinabs.reset_states``), so calls are independent.

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> run_frames(seq, torch.zeros(8, 5, 16, 16)).shape
        torch.Size([8, 5])
    """
    sinabs.reset_states(module)
    out = module(frames)
    if isinstance(out, tuple):  # nirtorch's GraphExecutor returns (output, state)
        out = out[0]
    sinabs.reset_states(module)
    return out.reshape(out.shape[0], -1)


def spiking_q_values(
    snn: nn.Module,
    states: torch.Tensor,
    *,
    num_timesteps: int | None = None,
    batch_size: int = 512,
) -> torch.Tensor:
    """Q-values of a spiking network: output summed over the T time steps of each decision.

    Each state is presented at every time step; neuron states are reset before every batch, so
    decisions are independent (``sinabs.reset_states``).

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or any sinabs module taking ``(B*T, C, H, W)``.
        states: ``[..., C, H, W]`` (bool/int/float).
        num_timesteps: T; inferred from the network when omitted.
        batch_size: decisions per forward pass.

    Returns:
        ``[..., A]`` float tensor (spike counts for a spiking readout; ties are possible).

    Examples:
        >>> import sinabs, torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> spiking_q_values(seq, torch.zeros(3, 2, 5, 16, 16)).shape
        torch.Size([3, 2, 5])
    """
    net = getattr(snn, "spiking_net", snn)
    if isinstance(net, sinabs.Network):
        net = net.spiking_model
    steps = infer_num_timesteps(snn, num_timesteps)
    if states.dim() < 3:
        raise ValueError(f"states must be [..., C, H, W], got shape {tuple(states.shape)}")
    lead = states.shape[:-3]
    flat = states.reshape(-1, *states.shape[-3:]).to(
        device=module_device(net), dtype=torch.get_default_dtype()
    )
    outputs = []
    with torch.no_grad():
        for chunk in flat.split(batch_size):
            frames = (
                chunk.unsqueeze(1).expand(-1, steps, *chunk.shape[1:]).reshape(-1, *chunk.shape[1:])
            )
            out = run_frames(net, frames)
            outputs.append(out.reshape(chunk.shape[0], steps, -1).sum(1))
    return torch.cat(outputs).reshape(*lead, -1)
