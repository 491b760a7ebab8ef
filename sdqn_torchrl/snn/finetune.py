"""SNN-aware fine-tuning of a distilled student: train its weights through the converted SNN.

Distillation (``distill``) makes the student's argmax match the teacher's *in the ANN*; the IF
neurons then quantise every activation to a few spike counts (T=4), and a state whose top two
actions were close in the ANN can flip in the SNN. This stage closes that gap directly: the
student is converted exactly as ``sdqn-convert`` will convert it (same T, k, spike mode, readout,
IF settings), the loss is the cross-entropy between the SNN's output spike counts and the
teacher's greedy actions, and the gradient flows through sinabs' surrogate spike gradients
(backpropagation through the T steps). The trained SNN weights are written back into the
student ANN (the first layer divided by k again), so the artefact is still a bias-free
``PaperQNet`` and every later stage (convert, evaluate, export) is unchanged.

This goes beyond the paper's recipe (distil, then convert): it is the "hybrid conversion"
step of Rathi et al. (ICLR 2020), conversion followed by a few epochs of spike-based training.
Reports keep both numbers apart (CR after distillation alone, CR after this stage).
"""

from __future__ import annotations

import copy
import logging
import math
import time

import torch
from torch import nn
from tqdm.auto import tqdm

from sdqn_torchrl.snn.network import SpikingQNet
from sdqn_torchrl.snn.sequence import WEIGHT_LAYERS

# The distillation loop's training helpers (the same split and epoch as distill): the training
# package imports sdqn_torchrl.snn, so sdqn_torchrl.snn/__init__ loads this module on first use.
from sdqn_torchrl.training.distill import (
    _batched,
    _module_device,
    cross_entropy_epoch,
    holdout_split,
)

__all__ = ["spiking_finetune"]

logger = logging.getLogger(__name__)


def _weight_layers(net: nn.Module) -> list[nn.Module]:
    return [m for m in net.modules() if isinstance(m, WEIGHT_LAYERS)]


def _write_back(snn: SpikingQNet, student: nn.Module, first_layer_scale: float) -> None:
    """Copy the SNN's weights into the student (undo the first-layer scale k)."""
    src, dst = _weight_layers(snn.spiking_net), _weight_layers(student)
    if len(src) != len(dst):
        raise RuntimeError(
            f"the SNN has {len(src)} weight layers, the student {len(dst)}: not a conversion of it"
        )
    with torch.no_grad():
        for i, (s, d) in enumerate(zip(src, dst)):
            d.weight.copy_(s.weight / first_layer_scale if i == 0 else s.weight)


def spiking_finetune(
    student: nn.Module,
    observations: torch.Tensor,
    labels: torch.Tensor,
    *,
    timesteps: int = 4,
    first_layer_scale: float = 7.0,
    spike_mode: str = "multi",
    readout: str = "spikes",
    epochs: int = 3,
    batch_size: int = 128,
    lr: float = 1e-4,
    holdout_fraction: float = 0.1,
    holdout_groups: torch.Tensor | None = None,
    seed: int = 0,
    device: str | torch.device | None = None,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Fine-tune a bias-free student so that its SNN reproduces the teacher's greedy actions.

    Args:
        student: a bias-free ANN (e.g. the output of ``distill``); trained in place and returned.
        observations: states ``[N, C, H, W]`` (bool or float).
        labels: the teacher's greedy actions ``[N]`` (integers).
        timesteps, first_layer_scale, spike_mode, readout: the conversion settings the SNN will
            be deployed with (``cfg.convert``); the fine-tuning is specific to them.
        epochs: passes over the training split (0 returns the student unchanged, with a report).
        batch_size: states per Adam step (each state is simulated for ``timesteps`` steps).
        lr: Adam learning rate.
        holdout_fraction: share of states held out to measure SNN/teacher agreement, which
            selects the returned epoch (the converted input student counts as epoch 0).
        holdout_groups: one group id per state (e.g. its episode): hold out whole groups
            (see ``sdqn_torchrl.training.distill.holdout_split``). Default: single states.
        seed: split and minibatch order (the global RNG is not touched).
        device: where to train (default: the student's device).
        progress: tqdm bar over epochs.

    Returns:
        ``(student, report)``; the report has ``history`` (per epoch ``train_loss``,
        ``heldout_agreement``, ``seconds``), ``initial_agreement``, ``final_agreement`` (SNN vs
        teacher on the held-out split, for the returned student), ``best_epoch`` and ``config``.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> student = PaperQNet(5, 5, bias=False)
        >>> states = torch.rand(32, 5, 16, 16) < 0.05
        >>> labels = torch.randint(0, 5, (32,))
        >>> student, report = spiking_finetune(student, states, labels, epochs=1, progress=False)
        >>> sorted(report)[:3]
        ['best_epoch', 'config', 'final_agreement']
    """
    if isinstance(epochs, bool) or int(epochs) != epochs or epochs < 0:
        raise ValueError(f"epochs must be an integer >= 0, got {epochs!r}")
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be > 0, got {lr!r}")
    if not 0.0 <= holdout_fraction < 1.0:
        raise ValueError(f"holdout_fraction must be in [0, 1), got {holdout_fraction!r}")
    biased = [m for m in _weight_layers(student) if m.bias is not None]
    if biased:
        raise ValueError(
            "spiking_finetune needs a bias-free student (the SNN has no biases); distil one first "
            "with sdqn_torchrl.training.distill(teacher, observations)."
        )
    labels = labels.reshape(-1).long().cpu()
    obs = observations.reshape(-1, *observations.shape[-3:])
    n = obs.shape[0]
    if labels.numel() != n:
        raise ValueError(f"{labels.numel()} labels for {n} states; pass one label per state")
    if n < 2:
        raise ValueError(f"spiking_finetune needs at least 2 states, got {n}")
    device = torch.device(device) if device is not None else _module_device(student)
    student = student.to(device)
    # AvgPool stays AvgPool here (sum_pool=False): the same function as the deployed SumPool form
    # (see SpikingQNet.from_ann), and the weights then map back to the ANN by undoing k only.
    snn = SpikingQNet.from_ann(
        student,
        timesteps=timesteps,
        first_layer_scale=first_layer_scale,
        spike_mode=spike_mode,
        readout=readout,
        sum_pool=False,
        engine="sinabs",
    ).to(device)
    snn.requires_grad_(True)

    generator = torch.Generator().manual_seed(int(seed))
    train_idx, eval_idx, n_heldout = holdout_split(
        n, holdout_fraction, generator, groups=holdout_groups
    )
    eval_obs, eval_labels = obs[eval_idx], labels[eval_idx]

    def agreement() -> float:
        # the fast engine computes the same function, several times quicker, without gradients
        snn.eval()
        snn.engine = "fast"
        try:
            out = _batched(snn, eval_obs, 1024, device)
        finally:
            snn.engine = "sinabs"
        return float((out.argmax(-1) == eval_labels).float().mean())

    optimizer = torch.optim.Adam(snn.parameters(), lr=lr)
    initial = agreement()
    best = (initial, 0, copy.deepcopy(snn.state_dict()))
    history: list[dict] = []
    bar = tqdm(range(1, int(epochs) + 1), desc="snn-finetune", disable=not progress, leave=False)
    for epoch in bar:
        start = time.perf_counter()
        snn.train()
        order = train_idx[torch.randperm(train_idx.numel(), generator=generator)]
        # Logits = output spike counts (values x T): integer-spaced, so the loss keeps pushing
        # until the teacher's action leads by whole spikes, not by a tie.
        loss_sum, _ = cross_entropy_epoch(
            lambda x: snn(x) * snn.timesteps, obs, labels, order, batch_size, optimizer, device
        )
        agree = agreement()
        history.append(
            {
                "epoch": epoch,
                "train_loss": loss_sum / train_idx.numel(),
                "heldout_agreement": agree,
                "seconds": time.perf_counter() - start,
            }
        )
        if agree > best[0]:
            best = (agree, epoch, copy.deepcopy(snn.state_dict()))
        bar.set_postfix(loss=f"{history[-1]['train_loss']:.4f}", agree=f"{agree:.4f}")
        logger.info(
            "snn-finetune epoch %d/%d: train loss %.5f, held-out SNN agreement %.5f (%.0f s)",
            epoch,
            epochs,
            history[-1]["train_loss"],
            agree,
            history[-1]["seconds"],
        )

    snn.load_state_dict(best[2])
    _write_back(snn, student, float(first_layer_scale))
    report = {
        "history": history,
        "initial_agreement": initial,
        "final_agreement": best[0],
        "best_epoch": best[1],
        "num_train": int(train_idx.numel()),
        "num_heldout": int(n_heldout),
        "config": {
            "timesteps": int(timesteps),
            "first_layer_scale": float(first_layer_scale),
            "spike_mode": spike_mode,
            "readout": readout,
            "epochs": int(epochs),
            "batch_size": int(batch_size),
            "lr": lr,
            "holdout_fraction": holdout_fraction,
            "holdout_by": "state" if holdout_groups is None else "group",
            "seed": int(seed),
            "device": str(device),
        },
    }
    return student.eval(), report
