"""Neuromorphic export of converted spiking Q-networks: Speck check and configuration, chip
quantisation, NIR, and energy / latency reports (the chip side; the spiking network itself, its
conversion and its conversion rate live in :mod:`sdqn_torchrl.snn`).

Nothing here imports samna (SynSense's SDK; the PyPI package is a placeholder that pip-installs the
binary on import) or the ``sinabs.backend.dynapcnn`` package ``__init__`` that imports it, except
:func:`make_speck_config` after :func:`samna_status` has confirmed that the real SDK is installed.
"""

from __future__ import annotations

from sdqn_torchrl.export.chip_network import chip_layers, prepare_chip_network, with_spiking_readout
from sdqn_torchrl.export.deploy import SpeckExport, make_speck_config
from sdqn_torchrl.export.discretize import STATE_BITS, WEIGHT_BITS, discretize_for_speck
from sdqn_torchrl.export.energy import (
    CONTEXT_FACTS,
    ENERGY_CONSTANTS,
    PAPER_TABLE_III,
    EnergyConstant,
    EnergyReport,
    count_macs,
    energy_report,
    energy_table,
    paper_table_iii_markdown,
)
from sdqn_torchrl.export.nir import (
    NIRExportReport,
    check_nir_roundtrip,
    export_nir,
    load_nir,
    to_nir_graph,
)
from sdqn_torchrl.export.samna_check import (
    SamnaStatus,
    SamnaUnavailableError,
    require_real_samna,
    samna_status,
)
from sdqn_torchrl.export.speck import SpeckReport, speck_report
from sdqn_torchrl.export.speck_limits import SPECK_DATASHEET_LIMITS, SpeckCore, SpeckLayer

__all__ = [
    "CONTEXT_FACTS",
    "ENERGY_CONSTANTS",
    "PAPER_TABLE_III",
    "SPECK_DATASHEET_LIMITS",
    "STATE_BITS",
    "WEIGHT_BITS",
    "EnergyConstant",
    "EnergyReport",
    "NIRExportReport",
    "SamnaStatus",
    "SamnaUnavailableError",
    "SpeckCore",
    "SpeckExport",
    "SpeckLayer",
    "SpeckReport",
    "check_nir_roundtrip",
    "chip_layers",
    "count_macs",
    "discretize_for_speck",
    "energy_report",
    "energy_table",
    "export_nir",
    "load_nir",
    "make_speck_config",
    "paper_table_iii_markdown",
    "prepare_chip_network",
    "require_real_samna",
    "samna_status",
    "speck_report",
    "to_nir_graph",
    "with_spiking_readout",
]
