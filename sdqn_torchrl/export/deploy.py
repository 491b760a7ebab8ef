"""Real Speck export with SynSense's samna SDK: chip configuration, config files, deployment.

Needs the binary samna SDK (see :mod:`sdqn_torchrl.export.samna_check`); with only the PyPI
placeholder installed every function here raises :class:`SamnaUnavailableError` *before* anything
imports samna or ``sinabs.backend.dynapcnn``. The configuration is sinabs'
``DynapcnnNetwork(...).make_config(...)``, built from the same chip-ready network that
:func:`~sdqn_torchrl.export.speck.speck_report` checks and
:func:`~sdqn_torchrl.export.discretize.discretize_for_speck` simulates.

Written against sinabs 3.1.3's API; the hardware path could not be exercised here (no samna SDK,
no device), only the guard that refuses to run without them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sdqn_torchrl.export.chip_network import prepare_chip_network
from sdqn_torchrl.export.samna_check import SamnaUnavailableError, require_real_samna

__all__ = ["SpeckExport", "SamnaUnavailableError", "make_speck_config"]


@dataclass
class SpeckExport:
    """A samna configuration for one network, and (optionally) the device it runs on.

    Attributes:
        device: samna device id, e.g. ``"speck2fmodule"`` or ``"speck2edevkit:0"``.
        config: the samna configuration object.
        network: the sinabs ``DynapcnnNetwork``.
        layer2core_map: ``{layer index: core}``.
        files: paths written (``config.json`` description, ``config.bin`` flash image if the chip
            module supports it).
        deployed: whether the configuration was applied to an attached device.
    """

    device: str
    config: Any
    network: Any
    layer2core_map: dict[int, int]
    files: dict[str, str] = field(default_factory=dict)
    deployed: bool = False

    def q_values(self, states: torch.Tensor, num_timesteps: int, dt: float = 1e-3) -> torch.Tensor:
        """Run decisions on the attached chip: output spike counts per action, ``[N, A]``.

        Each state is streamed as ``num_timesteps`` identical event frames
        (``ChipFactory.raster_to_events``) into the entry core; output events of the exit core are
        counted per feature. Untested here (needs hardware).
        """
        if not self.deployed:
            raise RuntimeError(
                "Not deployed: call make_speck_config(..., deploy=True) with a device attached."
            )
        from sinabs.backend.dynapcnn.chip_factory import ChipFactory

        factory = ChipFactory(self.device)
        entry = self.layer2core_map[min(self.layer2core_map)]
        exit_core = self.layer2core_map[max(self.layer2core_map)]
        num_actions = self.network.dynapcnn_layers[max(self.layer2core_map)].get_neuron_shape()[0]
        results = []
        for state in states.reshape(-1, *states.shape[-3:]):
            raster = state.float().unsqueeze(0).expand(num_timesteps, *state.shape)
            self.network.reset_states()
            events = self.network(factory.raster_to_events(raster, layer=entry, dt=dt))
            counts = torch.zeros(num_actions)
            for event in events:
                if getattr(event, "layer", None) == exit_core:
                    counts[int(event.feature)] += 1
            results.append(counts)
        return torch.stack(results).reshape(*states.shape[:-3], num_actions)


def make_speck_config(
    snn: nn.Module,
    device: str = "speck2fmodule",
    *,
    input_shape: Sequence[int] | None = None,
    num_timesteps: int | None = None,
    out_dir: str | Path | None = None,
    monitor_layers: list | str | None = None,
    deploy: bool = False,
) -> SpeckExport:
    """Build (and save, and optionally deploy) the samna configuration for a spiking Q-network.

    Args:
        snn: ``SpikingQNet``, ``sinabs.Network`` or sinabs ``nn.Sequential`` (bias-free).
        device: sinabs device id: ``"speck2e"``, ``"speck2edevkit"``, ``"speck2fmodule"`` or
            ``"speck2fdevkit"`` (optionally ``":<index>"``). The paper used a Speck2e.
        input_shape: ``(C, H, W)``; read from ``snn`` when omitted.
        num_timesteps: T; read from ``snn`` when omitted.
        out_dir: directory for ``speck_config.json`` (layer-to-core map, per-core settings with
            the integer weights) and ``speck_config.bin`` (flash image, when samna offers
            ``configuration_to_flash_binary`` for the chip).
        monitor_layers: passed to ``make_config`` (default: the output layer).
        deploy: apply the configuration to the attached device (``DynapcnnNetwork.to(device)``).

    Returns:
        A :class:`SpeckExport`.

    Raises:
        SamnaUnavailableError: the binary samna SDK is not installed (e.g. only the placeholder);
            nothing is imported or installed in that case.
        IOError: ``deploy=True`` but no such device is attached.

    Examples:
        >>> import sinabs
        >>> from sdqn_torchrl.modules.qnet import PaperQNet
        >>> seq = sinabs.from_model(PaperQNet(bias=False).net, num_timesteps=4).spiking_model
        >>> try:
        ...     make_speck_config(seq, "speck2edevkit", input_shape=(5, 16, 16))
        ... except SamnaUnavailableError as err:
        ...     print("placeholder" in str(err) or "not installed" in str(err))
        True
    """
    require_real_samna()  # before anything below can import samna
    from sinabs.backend.dynapcnn import DynapcnnNetwork
    from sinabs.backend.dynapcnn.chip_factory import ChipFactory

    seq, shape, _, notes = prepare_chip_network(snn, input_shape, num_timesteps=num_timesteps)
    network = DynapcnnNetwork(seq, input_shape=shape, discretize=True)
    config = network.make_config(
        layer2core_map="auto", device=device, monitor_layers=monitor_layers
    )
    layer2core_map = {int(k): int(v) for k, v in network.layer2core_map.items()}
    export = SpeckExport(
        device=device, config=config, network=network, layer2core_map=layer2core_map
    )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        builder = ChipFactory(device).get_config_builder()
        description = {
            "device": device,
            "input_shape": list(shape),
            "layer2core_map": {str(k): v for k, v in layer2core_map.items()},
            "notes": notes,
            "layers": {
                str(index): builder.get_dynapcnn_layer_config_dict(
                    layer=layer,
                    layer2core_map=layer2core_map,
                    destination_indices=network.layer_destination_map[index],
                )
                for index, layer in network.dynapcnn_layers.items()
            },
        }
        json_path = out / "speck_config.json"
        json_path.write_text(json.dumps(description, default=_json_default))
        export.files["json"] = str(json_path)
        to_flash = getattr(builder.get_samna_module(), "configuration_to_flash_binary", None)
        if to_flash is not None:
            bin_path = out / "speck_config.bin"
            bin_path.write_bytes(bytes(to_flash(config)))
            export.files["bin"] = str(bin_path)
    if deploy:
        try:
            network.to(device=device, monitor_layers=monitor_layers)
        except OSError as err:
            raise OSError(
                f"Could not deploy to {device!r}: {err} Connect the board (check `samna.device."
                "get_all_devices()`), or call make_speck_config without deploy=True to only build and "
                "save the configuration."
            ) from err
        export.deployed = True
    return export


def _json_default(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    return str(value)
