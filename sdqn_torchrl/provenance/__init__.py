"""Provenance of committed results: archive a run's artefacts, check every file's command.

The convention (checked by ``tests/test_results_manifest.py``; the documentation's results
pages show it to users):

* A **results folder** is a directory under ``results/`` holding a ``MANIFEST.yaml``; it covers
  every file below it that no deeper ``MANIFEST.yaml`` covers (``results/MANIFEST.yaml`` covers
  the top-level files). The manifest lists each file with the command that wrote it::

      docs: [HISTORY.md]              # prose written by hand (README.md counts everywhere)
      scripts: [fleet_stages.sh]      # committed code kept next to the results it produced
      commands:
        - run: sdqn-convert experiment=guided_8agv source=results/fleet_8agv ...
          writes: [conversion.csv, conversion.md, cr_vs_timesteps.png, snn.json]
          note: optional free text (when, where, load)
          copied_from: optional; see below

  ``run`` is one concrete command line, run from the repository root, no shell variables; a
  ``<placeholder>`` may stand for an input that is gone (``sdqn-compare <run> --out results/x``)
  but never for where the command writes. ``writes`` are paths relative to the manifest's folder.
  A symbolic link (``policy.pt`` -> ``train/policy_best.pt``, the input name the stages read) is
  listed with its ``ln -s`` command and must point at a file inside ``results/``.
* ``copied_from`` marks files of runs made before this convention whose run directory is gone:
  the command ran in ``copied_from`` and the file was copied from there unchanged, under the
  name and relative path that ``run`` (the same command pointed at this folder) writes. New
  results never use it: they are written in place or archived. A file that was *renamed*
  (a suffix added by hand) cannot be listed at all; it was removed (``results/HISTORY.md``).
* Files a command wrote elsewhere (a run directory outside ``results/``) are brought in by
  :func:`archive_files` (``sdqn-archive``), which copies them under their original relative
  path and records their provenance in that folder's ``ARCHIVE.json``: the source path, the
  SHA-256 and size of each file, the run's ``config.json`` and Hydra overrides, the archive
  command line and the time. Archived files need no manifest entry.

:func:`check_results` verifies, for every file on disk under ``results/`` (files git ignores
excepted): it is accounted for (listed in its manifest, or in an ``ARCHIVE.json`` with an
unchanged SHA-256, or a ``README.md`` / ``MANIFEST.yaml`` / ``ARCHIVE.json``); every listed file
exists; and a listed file sits at a path its command writes. Where a command writes is derived
from the command line itself (:func:`command_outputs`): the ``sdqn-*`` apps from their
``source=`` / ``hydra.run.dir=`` / ``resume=`` / suffix overrides and the names each stage
writes, a benchmark from its ``--out`` (or that option's default in the script), any other
command only if the file's path appears in it. A renamed copy
(``cp run/eval.csv results/x/train_eval.csv``) therefore fails: ``sdqn-train ...
hydra.run.dir=run`` writes ``run/eval.csv``. :func:`check_doc_links` checks that documents cite
only files that exist (a path followed by a dagger marks a file removed on purpose).

>>> import tempfile, pathlib
>>> run, out = (pathlib.Path(tempfile.mkdtemp()) for _ in range(2))
>>> _ = (run / "eval.csv").write_text("frames,completion_degree\\n128,0.0\\n")
>>> record = archive_files(run, out, ["eval.csv"], command="sdqn-archive ...")
>>> sorted(record["files"])
['eval.csv']
>>> (out / "eval.csv").read_text() == (run / "eval.csv").read_text()
True
>>> verify_archive(out)
[]
"""

from __future__ import annotations

from sdqn_torchrl.provenance.archive import (
    ARCHIVE_NAME,
    archive_files,
    forget_archived,
    verify_archive,
)
from sdqn_torchrl.provenance.check import MANIFEST_NAME, check_doc_links, check_results
from sdqn_torchrl.provenance.commands import command_outputs

__all__ = [
    "ARCHIVE_NAME",
    "MANIFEST_NAME",
    "archive_files",
    "forget_archived",
    "verify_archive",
    "command_outputs",
    "check_results",
    "check_doc_links",
]
