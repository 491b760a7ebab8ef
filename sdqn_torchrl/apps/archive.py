"""``sdqn-archive``: copy named artefacts of a run into a results folder, with provenance.

Every file keeps its name and relative path (``export/speck_report.md`` stays
``export/speck_report.md``); ``out/ARCHIVE.json`` records, per file, the source path, SHA-256,
size, this command line and the time, and per run its ``config.json`` and Hydra overrides.
``tests/test_results_manifest.py`` accepts archived files without a manifest entry as long as
their bytes still match (see :mod:`sdqn_torchrl.provenance`).

Examples::

    sdqn-archive source=runs/guided_8agv_rich out=results/fleet_8agv/train_9planes \\
        files=[eval.csv,learning_curve.png,config.json]
    sdqn-archive source=/tmp/qs/run out=results/quickstart files=[eval.csv,export/speck_report.md]
    sdqn-archive out=results/protocol_1agv forget=[snn.json]   # now written in place by sdqn-convert
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sdqn_torchrl.apps._hydra import CONFIG_PATH, user_errors


def _command_line() -> str:
    prog = Path(sys.argv[0]).name
    head = ["sdqn-archive"] if prog == "sdqn-archive" else ["python", "-m", __spec__.name]
    return shlex.join(head + sys.argv[1:])


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="archive")
@user_errors("sdqn-archive")
def main(cfg: DictConfig) -> None:
    from sdqn_torchrl.provenance import ARCHIVE_NAME, archive_files, forget_archived

    if cfg.forget:
        if not cfg.out or cfg.files:
            raise ValueError("forget=[...] takes out=<results folder> and no files=")
        forget_archived(cfg.out, [str(f) for f in cfg.forget])
        print(
            f"{Path(cfg.out) / ARCHIVE_NAME}: no longer records {', '.join(map(str, cfg.forget))}"
        )
        return
    if not cfg.source or not cfg.out:
        raise ValueError(
            "source=<run directory> and out=<results folder> are required, e.g. "
            "sdqn-archive source=runs/x out=results/x files=[eval.csv]"
        )
    record = archive_files(
        cfg.source,
        cfg.out,
        [str(f) for f in cfg.files],
        command=_command_line(),
        overwrite=bool(cfg.overwrite),
    )
    for name in cfg.files:
        entry = record["files"][str(name)]
        print(f"{Path(cfg.out) / str(name)}  sha256 {entry['sha256'][:16]}  <- {entry['source']}")
    print(f"provenance: {Path(cfg.out) / ARCHIVE_NAME}")


if __name__ == "__main__":
    main()
