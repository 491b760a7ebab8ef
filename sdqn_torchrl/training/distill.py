"""Hard-label distillation of a trained Q-network into a bias-free student (the paper's Fig. 3).

Before conversion, the paper fine-tunes a copy of the trained ANN on the states it visited: the
frozen teacher's greedy actions (argmax of its Q-values) are one-hot labels, the student (same
architecture, no biases, initialised from the teacher) is trained with cross-entropy. The student's
outputs become one-hot-like, with a wide margin between the chosen action and the others, so the
argmax survives the IF neurons' quantisation at few time steps; it is also bias-free, as the chip
wants. The price: the student keeps the teacher's ranking of the best action only, not its Q-values.
"""

from __future__ import annotations

import copy
import functools
import logging
import math
import time
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from tqdm.auto import tqdm

__all__ = ["bias_free_copy", "distill", "spike_count_logits"]

logger = logging.getLogger(__name__)

_WEIGHT_LAYERS = (nn.Conv2d, nn.Linear)


def bias_free_copy(net: nn.Module) -> nn.Module:
    """Deep copy of ``net`` with every Conv2d / Linear bias removed (weights kept).

    For a ``PaperQNet`` this is ``PaperQNet(..., bias=False)`` initialised from ``net``'s weights
    (its ``bias`` attribute, hence ``architecture()``, says ``False``).

    Examples:
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> student = bias_free_copy(PaperQNet(5, 5))
        >>> student.architecture()["bias"], student.net[0].bias is None
        (False, True)
    """
    student = copy.deepcopy(net)
    for layer in student.modules():
        if isinstance(layer, _WEIGHT_LAYERS) and layer.bias is not None:
            layer.bias = None
    if isinstance(getattr(student, "bias", None), bool):
        student.bias = False
    return student.requires_grad_(True)


def _event_ndim(net: nn.Module) -> int:
    first = next((m for m in net.modules() if isinstance(m, _WEIGHT_LAYERS)), None)
    return 1 if isinstance(first, nn.Linear) else 3


def _module_device(net: nn.Module) -> torch.device:
    return next((p.device for p in net.parameters()), torch.device("cpu"))


def holdout_split(
    n: int,
    fraction: float,
    generator: torch.Generator,
    groups: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Random ``(train, evaluation, num_heldout)`` index split of ``n`` states.

    At least one state on each side when ``fraction > 0``; with ``fraction == 0`` the evaluation
    indices are the training ones. With ``groups`` (one id per state, e.g. its episode) whole
    groups go to one side: ``round(fraction x groups)`` of them (at least one, and one left to
    train on) are held out, so the held-out agreement measures states of trajectories the student
    never saw instead of near-copies of its training states (consecutive states of one episode
    differ by one move).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> episodes = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 3, 3])
        >>> train, held, n = holdout_split(10, 0.25, g, groups=episodes)
        >>> bool(set(episodes[train].tolist()).isdisjoint(episodes[held].tolist())), n == len(held)
        (True, True)
    """
    if groups is None:
        perm = torch.randperm(n, generator=generator)
        n_heldout = int(round(n * fraction))
        if fraction > 0:
            n_heldout = min(max(n_heldout, 1), n - 1)
        heldout_idx, train_idx = perm[:n_heldout], perm[n_heldout:]
        return train_idx, (heldout_idx if n_heldout else train_idx), n_heldout
    groups = torch.as_tensor(groups).reshape(-1)
    if groups.numel() != n:
        raise ValueError(
            f"holdout_groups has {groups.numel()} ids for {n} states; pass one per state, "
            "in the observations' order"
        )
    ids, inverse = torch.unique(groups, return_inverse=True)
    if fraction > 0 and ids.numel() < 2:
        raise ValueError(
            f"a held-out split by group needs at least 2 groups (episodes), got {ids.numel()}: "
            "collect more episodes or split by state"
        )
    n_groups = int(round(ids.numel() * fraction))
    if fraction > 0:
        n_groups = min(max(n_groups, 1), ids.numel() - 1)
    held_groups = torch.zeros(ids.numel(), dtype=torch.bool)
    held_groups[torch.randperm(ids.numel(), generator=generator)[:n_groups]] = True
    held = held_groups[inverse]
    heldout_idx, train_idx = held.nonzero().squeeze(1), (~held).nonzero().squeeze(1)
    n_heldout = int(heldout_idx.numel())
    return train_idx, (heldout_idx if n_heldout else train_idx), n_heldout


def _floor_ste(value: torch.Tensor, timesteps: int, single_spike: bool) -> torch.Tensor:
    """``floor(T x) / T`` (at most ``T`` spikes: ``single_spike``) forward, identity backward."""
    counts = torch.floor(value * timesteps)
    if single_spike:
        counts = counts.clamp(max=timesteps)
    return value + (counts / timesteps - value).detach()


def spike_count_logits(
    net: nn.Module,
    x: torch.Tensor,
    timesteps: int,
    first_layer_scale: float,
    spike_mode: str = "multi",
) -> torch.Tensor:
    """The ANN's forward pass with every ReLU replaced by the IF neurons' spike-count quantisation.

    The converted SNN (``SpikingQNet.from_ann``: IF neurons, threshold 1, subtractive reset,
    the first layer's weights times ``k``) fed a constant current ``I`` for ``T`` steps emits
    exactly ``floor(T I)`` spikes, so its rates are multiples of ``1/T``. Here each ReLU output
    ``r`` becomes ``floor(T r) / T`` (straight-through gradient: the ReLU's), the input is
    scaled by ``k``, and the output layer is quantised like the SNN's spiking readout; the
    result is returned as spike counts (x T), the logits of hard-label cross-entropy. Deeper
    layers get uneven spike trains in the SNN, so this is the SNN's function up to its
    temporal effects (early spikes, the membrane floor): a cheap proxy (one ANN pass instead
    of T steps) for quantisation-aware distillation, which ``spiking_finetune`` then finishes
    on the real SNN.

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> net = PaperQNet(5, 5, bias=False)
        >>> counts = spike_count_logits(net, torch.rand(2, 5, 16, 16).lt(0.1).float(), 4, 7.0)
        >>> counts.shape, bool(counts.detach().frac().eq(0).all())
        (torch.Size([2, 5]), True)
    """
    single = spike_mode == "single"
    layers = [m for m in net.modules() if not list(m.children())]
    h = x * first_layer_scale
    for layer in layers:
        if isinstance(layer, nn.ReLU):
            h = _floor_ste(torch.relu(h), timesteps, single)
        else:
            h = layer(h)
    # the spiking readout: an IF layer after the last weight layer; its gradient passes
    # everywhere (a ReLU's would stop at the negative outputs the teacher's action must raise)
    clipped = torch.relu(h)
    return (h + (_floor_ste(clipped, timesteps, single) - h).detach()) * timesteps


def cross_entropy_epoch(
    logits_fn: Callable[[torch.Tensor], torch.Tensor],
    obs: torch.Tensor,
    labels: torch.Tensor,
    order: torch.Tensor,
    batch_size: int,
    optimizer: torch.optim.Optimizer,
    device: torch.device,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
) -> tuple[float, int]:
    """One pass of hard-label cross-entropy over ``obs[order]`` in minibatches.

    The loss is computed in fp32 whatever dtype ``logits_fn`` computes in.

    Returns the summed loss (x batch sizes) and the number of correct argmaxes.
    """
    loss_sum, correct = 0.0, 0
    for batch in order.split(int(batch_size)):
        x = obs[batch].to(device, torch.get_default_dtype())
        y = labels[batch].to(device)
        logits = logits_fn(x)
        loss = nn.functional.cross_entropy(logits.float(), y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        loss_sum += float(loss.detach()) * batch.numel()
        correct += int((logits.detach().argmax(-1) == y).sum())
    return loss_sum, correct


def _batched(net: nn.Module, obs: torch.Tensor, batch_size: int, device) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat(
            [
                net(chunk.to(device, torch.get_default_dtype())).cpu()
                for chunk in obs.split(batch_size)
            ]
        )


def distill(
    teacher: nn.Module,
    observations: torch.Tensor | TensorDictBase,
    *,
    teacher_q: torch.Tensor | None = None,
    key: NestedKey = "observation",
    q_key: NestedKey | None = None,
    student: nn.Module | None = None,
    epochs: int = 20,
    batch_size: int = 256,
    lr: float = 1e-4,
    weight_decay: float = 0.0,
    lr_schedule: str = "constant",
    holdout_fraction: float = 0.1,
    holdout_groups: torch.Tensor | None = None,
    keep_best: bool = True,
    seed: int = 0,
    device: str | torch.device | None = None,
    precision: str = "fp32",
    quantize: dict | None = None,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Train a bias-free student to reproduce the teacher's greedy actions.

    Args:
        teacher: the trained Q-network (``[..., C, H, W] -> [..., A]``); not modified.
        observations: visited states ``[N, C, H, W]`` (or ``[N, A, C, H, W]``, any leading dims;
            bool or float), or a tensordict holding them under ``key``.
        teacher_q: the teacher's Q-values for those states ``[..., A]`` (e.g. stored during
            collection); computed from ``teacher`` when omitted.
        key: observation entry of a tensordict input.
        q_key: teacher Q-value entry of a tensordict input (used when present and ``teacher_q``
            is omitted), e.g. ``("agents", "action_value")``.
        student: the network to train; default :func:`bias_free_copy` of the teacher.
        epochs: passes over the training split.
        batch_size: states per Adam step.
        lr: Adam learning rate (small: the student starts at the teacher).
        weight_decay: Adam weight decay.
        lr_schedule: ``"constant"`` or ``"cosine"`` (decays ``lr`` to 0 over all the epochs'
            steps: the last epochs fit the teacher's close calls that a constant rate jitters).
        holdout_fraction: share of states held out to measure teacher/student agreement
            (0 to train on everything; the report then uses the training states).
        holdout_groups: one group id per state (e.g. its episode, any leading dims like the
            observations'): the held-out share is then whole groups (see :func:`holdout_split`),
            an estimate of the agreement on unseen episodes rather than on neighbours of
            training states. Default: held-out states drawn one by one.
        keep_best: return the weights of the epoch with the best held-out agreement (the first
            such epoch, and the initial weights count as epoch 0).
        seed: the split and the minibatch order (the global RNG is not touched).
        device: where the student trains (default: the teacher's device).
        precision: ``"fp32"`` or ``"bf16"``: the training forward passes run in bf16 through
            the student's own ``set_precision`` (a ``PaperQNet`` / ``DuelingQNet``; fp32 master
            weights, fp32 loss; ~2-3x faster on a CPU with AMX or
            AVX-512-BF16, see ``sdqn_torchrl.training.precision``). The held-out agreement
            (hence keep-best) is always measured in fp32, the precision the student is
            converted in.
        quantize: quantisation-aware distillation for the SNN the student becomes: a dict
            of ``timesteps``, ``first_layer_scale`` and ``spike_mode`` (``cfg.convert``'s).
            The training forward passes are :func:`spike_count_logits` (fp32 only), and the
            held-out agreement (hence keep-best) is the converted SNN's (multi- or
            single-spike IF neurons, spike readout), not the ANN's.
        progress: show a tqdm bar over epochs.

    Returns:
        ``(student, report)``: the trained student (in eval mode, on ``device``) and a dict with
        ``history`` (per epoch: ``train_loss``, ``train_agreement`` (running, over the epoch's
        minibatches), ``heldout_loss``, ``heldout_agreement``, ``seconds``), ``initial_agreement``,
        ``final_agreement`` (of the returned student), ``best_epoch``, ``num_train``,
        ``num_heldout``, ``label_counts`` (teacher actions over all states) and ``config``.
        Agreement is the fraction of held-out states where argmax(student) = argmax(teacher).

    Examples:
        >>> import torch
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> teacher = PaperQNet(5, 5)
        >>> states = torch.rand(64, 5, 16, 16) < 0.05
        >>> student, report = distill(teacher, states, epochs=1, batch_size=32, progress=False)
        >>> student.net[0].bias is None, len(report["history"])
        (True, 1)
    """
    if isinstance(observations, TensorDictBase):
        if teacher_q is None and q_key is not None and q_key in observations.keys(True):
            teacher_q = observations.get(q_key)
        observations = observations.get(key)
    if not isinstance(observations, torch.Tensor):
        raise TypeError(
            f"observations must be a tensor or a tensordict, got {type(observations).__name__}"
        )
    for name, value, low in (("epochs", epochs, 1), ("batch_size", batch_size, 1)):
        if isinstance(value, bool) or int(value) != value or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if not 0.0 <= holdout_fraction < 1.0:
        raise ValueError(f"holdout_fraction must be in [0, 1), got {holdout_fraction!r}")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be > 0, got {lr!r}")
    if lr_schedule not in ("constant", "cosine"):
        raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {lr_schedule!r}")
    if precision not in ("fp32", "bf16"):
        raise ValueError(
            f"precision must be 'fp32' or 'bf16' (resolve 'auto' with "
            f"sdqn_torchrl.training.precision.resolve_precision), got {precision!r}"
        )

    if quantize is not None:
        if precision != "fp32":
            raise ValueError(
                "quantize= computes spike counts with floor(T x): pass precision='fp32' (bf16 "
                "rounding would move activations across spike thresholds)"
            )
        quantize = {
            "timesteps": int(quantize["timesteps"]),
            "first_layer_scale": float(quantize["first_layer_scale"]),
            "spike_mode": str(quantize.get("spike_mode", "multi")),
        }
        if quantize["spike_mode"] not in ("multi", "single"):
            raise ValueError(f"quantize spike_mode must be 'multi' or 'single', got {quantize}")

    nd = _event_ndim(teacher)
    if observations.dim() < nd + 1:
        raise ValueError(
            f"observations must be [N, C, H, W] (any leading dims), got shape "
            f"{tuple(observations.shape)}"
        )
    obs = observations.reshape(-1, *observations.shape[-nd:])
    n = obs.shape[0]
    if n < 2:
        raise ValueError(f"distill needs at least 2 states, got {n}")
    device = torch.device(device) if device is not None else _module_device(teacher)

    if teacher_q is None:
        frozen = copy.deepcopy(teacher).to(device).eval().requires_grad_(False)
        teacher_q = _batched(frozen, obs, max(batch_size, 1024), device)
        del frozen
    teacher_q = teacher_q.reshape(-1, teacher_q.shape[-1])
    if teacher_q.shape[0] != n:
        raise ValueError(
            f"teacher_q has {teacher_q.shape[0]} rows for {n} states; pass the Q-values of the same "
            "states, in the same order ([..., A] with the observations' leading dims)."
        )
    labels = teacher_q.argmax(-1).cpu()
    num_actions = teacher_q.shape[-1]

    generator = torch.Generator().manual_seed(int(seed))
    train_idx, eval_idx, n_heldout = holdout_split(
        n, holdout_fraction, generator, groups=holdout_groups
    )

    student = bias_free_copy(teacher) if student is None else student
    student = student.to(device)
    low_precision = precision != "fp32"
    if low_precision and not hasattr(student, "set_precision"):
        raise ValueError(
            f"precision={precision!r} needs a student with set_precision (PaperQNet, DuelingQNet), "
            f"got {type(student).__name__}: use precision='fp32'"
        )
    # bf16 convolutions are ~2x faster again in oneDNN's native channels-last layout; the
    # student is returned in the layout and precision it came in
    was_channels_last = bool(getattr(student, "_channels_last", False))
    was_precision = getattr(student, "precision", "fp32")
    if low_precision:
        student.channels_last_()
    optimizer = torch.optim.Adam(student.parameters(), lr=lr, weight_decay=weight_decay)
    steps_per_epoch = math.ceil(train_idx.numel() / int(batch_size))
    scheduler = (
        torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps_per_epoch * int(epochs))
        if lr_schedule == "cosine"
        else None
    )
    eval_obs, eval_labels = obs[eval_idx], labels[eval_idx]

    def evaluate() -> tuple[float, float]:
        student.eval()
        if quantize is not None:
            from sdqn_torchrl.snn import SpikingQNet

            snn = SpikingQNet.from_ann(student, readout="spikes", **quantize).to(device)
            logits = _batched(snn, eval_obs, max(batch_size, 1024), device) * snn.timesteps
        else:
            logits = _batched(student, eval_obs, max(batch_size, 1024), device)
        loss = float(nn.functional.cross_entropy(logits, eval_labels))
        return loss, float((logits.argmax(-1) == eval_labels).float().mean())

    forward = (
        student if quantize is None else functools.partial(spike_count_logits, student, **quantize)
    )
    initial_loss, initial_agreement = evaluate()
    best = (initial_agreement, 0, copy.deepcopy(student.state_dict()) if keep_best else None)
    history: list[dict] = []
    bar = tqdm(range(1, int(epochs) + 1), desc="distill", disable=not progress, leave=False)
    for epoch in bar:
        start = time.perf_counter()
        student.train()
        order = train_idx[torch.randperm(train_idx.numel(), generator=generator)]
        if low_precision:
            student.set_precision(precision)
        loss_sum, correct = cross_entropy_epoch(
            forward, obs, labels, order, batch_size, optimizer, device, scheduler
        )
        if low_precision:
            student.set_precision("fp32")  # keep-best reads the fp32 agreement
        heldout_loss, agreement = evaluate()
        history.append(
            {
                "epoch": epoch,
                "train_loss": loss_sum / train_idx.numel(),
                "train_agreement": correct / train_idx.numel(),
                "heldout_loss": heldout_loss,
                "heldout_agreement": agreement,
                "seconds": time.perf_counter() - start,
            }
        )
        if keep_best and agreement > best[0]:
            best = (agreement, epoch, copy.deepcopy(student.state_dict()))
        bar.set_postfix(loss=f"{history[-1]['train_loss']:.4f}", agree=f"{agreement:.4f}")
        # one line per epoch in the run's log (Hydra's job log): long runs show progress
        # even with progress=false
        logger.info(
            "distill epoch %d/%d: train loss %.5f, train agreement %.5f, held-out agreement "
            "%.5f (%.0f s)",
            epoch,
            epochs,
            history[-1]["train_loss"],
            history[-1]["train_agreement"],
            agreement,
            history[-1]["seconds"],
        )

    if low_precision:
        student.channels_last_(was_channels_last).set_precision(was_precision)
    if keep_best:
        student.load_state_dict(best[2])
        best_epoch, final_agreement = best[1], best[0]
    else:
        best_epoch, final_agreement = len(history), history[-1]["heldout_agreement"]
    report = {
        "history": history,
        "initial_agreement": initial_agreement,
        "initial_loss": initial_loss,
        "final_agreement": final_agreement,
        "best_epoch": best_epoch,
        "num_train": int(train_idx.numel()),
        "num_heldout": int(n_heldout),
        "agreement_on": "heldout" if n_heldout else "train",
        "label_counts": torch.bincount(labels, minlength=num_actions).tolist(),
        "config": {
            "epochs": int(epochs),
            "batch_size": int(batch_size),
            "lr": lr,
            "weight_decay": weight_decay,
            "lr_schedule": lr_schedule,
            "holdout_fraction": holdout_fraction,
            "holdout_by": "state" if holdout_groups is None else "group",
            "keep_best": keep_best,
            "seed": int(seed),
            "device": str(device),
            "precision": precision,
            "quantize": quantize,
        },
    }
    return student.eval(), report
