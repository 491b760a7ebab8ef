"""The spiking network in one place: ANN-to-SNN conversion, :class:`SpikingQNet`, running it,
the conversion rate (ties are misses) and SNN-aware fine-tuning.

``modules``, ``training`` and ``export`` import from here; ``export`` keeps only the chip side.

Modules: ``conversion`` (ANN checks, AvgPool -> SumPool, ``sinabs.from_model``), ``network``
(:class:`SpikingQNet`), ``fast_engine`` (its inference engine), ``sequence`` (the sinabs layer
sequence inside any spiking network, T, input shape), ``simulate`` (per-action values of any
sinabs network), ``metrics`` (CR, ties), ``policy`` (swap the SNN into a ``QValueActor``),
``finetune`` (training through the SNN's surrogate gradients).
"""

from __future__ import annotations

from sdqn_torchrl.snn.conversion import READOUTS, SPIKE_MODES, avgpool_to_sumpool, convert_ann
from sdqn_torchrl.snn.metrics import (
    conversion_rate,
    conversion_stats,
    decision_agreement,
    tied_fraction,
)
from sdqn_torchrl.snn.network import SpikingQNet
from sdqn_torchrl.snn.policy import to_spiking_policy
from sdqn_torchrl.snn.sequence import as_sinabs_sequential, infer_input_shape, infer_num_timesteps
from sdqn_torchrl.snn.simulate import run_frames, spiking_q_values

__all__ = [
    "READOUTS",
    "SPIKE_MODES",
    "SpikingQNet",
    "as_sinabs_sequential",
    "avgpool_to_sumpool",
    "conversion_rate",
    "conversion_stats",
    "convert_ann",
    "decision_agreement",
    "infer_input_shape",
    "infer_num_timesteps",
    "run_frames",
    "spiking_finetune",
    "spiking_q_values",
    "tied_fraction",
    "to_spiking_policy",
]


def __getattr__(name: str):
    # finetune uses the training package's distillation helpers, and the training package imports
    # this one: loaded on first use so that either can be imported first.
    if name == "spiking_finetune":
        from sdqn_torchrl.snn.finetune import spiking_finetune

        return spiking_finetune
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
