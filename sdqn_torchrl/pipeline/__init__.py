"""The pipeline after training: convert -> evaluate -> export, and the summary table.

Each stage is a function that reads the artefacts of the earlier ones from a run directory and
writes its own next to them, so the Hydra apps (``sdqn-convert``, ``sdqn-eval``, ``sdqn-export``,
``sdqn-pipeline``) are thin wrappers and every stage can be rerun alone. The stages before these
(collect -> distill) train a network and live in :mod:`sdqn_torchrl.training.stages`. Artefacts::

    run_dir/snn.json, conversion.md   SNN settings and conversion-rate tables (convert)
    run_dir/evaluation.json           ANN / SNN job metrics on the test jobs (evaluate)
    run_dir/shields.json, shields.md  every policy behind every shield (evaluate, eval.shields)
    run_dir/export/                   Speck report, NIR file, energy report (export)
    run_dir/pipeline_summary.md       the summary table
"""

from __future__ import annotations

from sdqn_torchrl.pipeline.convert import build_snn, load_snn, stage_convert
from sdqn_torchrl.pipeline.evaluate import shields_table, stage_evaluate, stage_evaluate_shields
from sdqn_torchrl.pipeline.export import stage_export
from sdqn_torchrl.pipeline.summary import summary_table

__all__ = [
    "build_snn",
    "load_snn",
    "shields_table",
    "stage_convert",
    "stage_evaluate",
    "stage_evaluate_shields",
    "stage_export",
    "summary_table",
]
