"""Every committed result file is written by a committed command, at the path that command writes.

Walks the repository's ``results/`` (the convention: :mod:`sdqn_torchrl.provenance`; each results
folder's ``MANIFEST.yaml`` lists its files with their commands, ``ARCHIVE.json`` records files
copied in by ``sdqn-archive``) and the documents that cite result files (the README, every
``README.md`` / hand-written ``docs:`` entry under ``results/``): every path they cite exists.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sdqn_torchrl.provenance import MANIFEST_NAME, check_doc_links, check_results

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"

pytestmark = pytest.mark.skipif(not RESULTS.is_dir(), reason="needs the source tree's results/")


def test_every_result_file_has_its_command():
    problems = check_results(RESULTS, ROOT)
    assert not problems, "results/ provenance:\n" + "\n".join(problems)


def _docs() -> list[Path]:
    docs = [ROOT / "README.md", *RESULTS.rglob("README.md")]
    for manifest in RESULTS.rglob(MANIFEST_NAME):
        data = yaml.safe_load(manifest.read_text()) or {}
        docs += [manifest.parent / d for d in data.get("docs", []) or []]
    return sorted({d for d in docs if d.is_file()})


def test_documents_cite_only_files_that_exist():
    problems = check_doc_links(_docs(), ROOT)
    assert not problems, "\n".join(problems)
