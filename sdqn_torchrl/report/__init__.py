"""Rebuild the paper's evidence from existing run directories, next to the paper's own numbers.

:func:`build_report` reads only files that earlier commands wrote (``conversion*.csv``,
``evaluation.json`` / ``shields.json``, ``eval.csv``, ``export/export.json``, benchmark
markdown) and writes ``README.md`` plus figures into ``cfg.out_dir``: Table I (architecture and
parameter count, from the model itself), Table II (CR and completion / action length per fleet
size, k and distillation), the CR-vs-T figure, the CL figure, the algorithm comparison,
Table III analogues (latency measured here, energy ESTIMATES) beside the paper's hardware numbers,
and the planner baselines. Every cell names the file it came from; a run that is missing is a
"not run" row, never a number. No training, no evaluation: it runs in seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sdqn_torchrl.report.curves import _section_curves, cut_to_budget
from sdqn_torchrl.report.readers import (
    architecture_rows,
    read_conversion,
    read_eval_csv,
    read_evaluations,
    run_dirs,
)
from sdqn_torchrl.report.tables import (
    _section_cr_vs_t,
    _section_planners,
    _section_table1,
    _section_table2,
    _section_table3,
)

__all__ = [
    "architecture_rows",
    "read_conversion",
    "read_evaluations",
    "read_eval_csv",
    "cut_to_budget",
    "run_dirs",
    "build_report",
]


def build_report(cfg: Any) -> Path:
    """Write ``cfg.out_dir/README.md`` and its figures; return the markdown path.

    Args:
        cfg: a :class:`~sdqn_torchrl.config.ReportConfig` (or Hydra's DictConfig of it).
    """
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [
        "# The paper's evidence, rebuilt from this repository's runs",
        "",
        "Written by `sdqn-report` (`conf/report/paper.yaml` names the run directories and holds "
        "the paper's numbers, transcribed from its tables). Every number below is read from the "
        "file named next to it; rows without a run say `not run`.",
        "",
    ]
    lines += _section_table1(cfg)
    lines += _section_table2(cfg)
    lines += _section_cr_vs_t(cfg, out_dir)
    lines += _section_curves(cfg, out_dir)
    lines += _section_table3(cfg)
    lines += _section_planners(cfg)
    path = out_dir / "README.md"
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path
