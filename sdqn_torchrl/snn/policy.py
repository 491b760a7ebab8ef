"""Swap a spiking network into a trained torchrl Q-value policy.

The returned policy keeps the ANN policy's keys, specs and action selection, so every tool that
runs the ANN policy (evaluation, rollouts, collectors) runs the spiking one unchanged.
"""

from __future__ import annotations

import copy

from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.modules import QValueModule

from sdqn_torchrl.snn.network import SpikingQNet

__all__ = ["to_spiking_policy"]


def _value_module_slot(policy: TensorDictModuleBase) -> TensorDictModule:
    qvalue = [m for m in policy.modules() if isinstance(m, QValueModule)]
    if len(qvalue) != 1:
        raise ValueError(
            f"Expected a policy with exactly one QValueModule (a torchrl QValueActor, possibly "
            f"inside a TensorDictSequential with exploration), found {len(qvalue)}."
        )
    key = qvalue[0].action_value_key
    slots = [
        m
        for m in policy.modules()
        if isinstance(m, TensorDictModule)
        and not isinstance(m, (TensorDictSequential, QValueModule))
        and key in m.out_keys
    ]
    if len(slots) != 1:
        raise ValueError(
            f"Expected exactly one TensorDictModule writing the action values {key!r} in front of "
            f"the QValueModule, found {len(slots)}."
        )
    return slots[0]


def to_spiking_policy(
    policy: TensorDictModuleBase, snn: SpikingQNet | None = None, **snn_kwargs
) -> TensorDictModuleBase:
    """A copy of a Q-value policy whose value network is replaced by its spiking version.

    The policy is a torchrl ``QValueActor`` (a ``SafeSequential`` of a ``TensorDictModule``
    around the Q-network and a ``QValueModule``), or any tensordict module containing one (e.g.
    with an exploration module). Keys, specs and action selection are kept, so every tool that
    runs the ANN policy runs the returned one.

    Args:
        policy: the trained ANN policy (left unchanged).
        snn: a ready :class:`SpikingQNet` (used as is, not copied); when omitted, it is converted
            from the policy's Q-network with ``SpikingQNet.from_ann(net, **snn_kwargs)``.
        **snn_kwargs: ``timesteps``, ``first_layer_scale``, ``spike_mode``, ``readout``, ...

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from torchrl.modules import QValueActor
        >>> from sdqn_torchrl.modules import PaperQNet
        >>> actor = QValueActor(PaperQNet(5, 5, bias=False), in_keys=["observation"],
        ...                     spec=Categorical(5))
        >>> spiking = to_spiking_policy(actor, timesteps=4, first_layer_scale=7.0)
        >>> td = spiking(TensorDict({"observation": torch.zeros(8, 5, 16, 16)}, [8]))
        >>> td["action"].shape
        torch.Size([8])
    """
    if snn is not None and snn_kwargs:
        raise ValueError(
            f"Pass either a converted snn or conversion options, not both (got {sorted(snn_kwargs)})."
        )
    if snn is not None and not isinstance(snn, SpikingQNet):
        raise TypeError(f"snn must be a SpikingQNet, got {type(snn).__name__}")
    slot = _value_module_slot(policy)
    ann = slot.module
    if snn is None:
        snn = SpikingQNet.from_ann(ann, **snn_kwargs)
    # Copy everything but the Q-network: the memo maps it straight to the SNN.
    spiking_policy = copy.deepcopy(policy, memo={id(ann): snn})
    return spiking_policy
