"""``python -m sdqn_torchrl.provenance [results dir]``: every problem of ``results/``, one a line."""

from __future__ import annotations

import sys

from sdqn_torchrl.provenance.check import check_results

found = check_results(sys.argv[1] if len(sys.argv) > 1 else "results")
print("\n".join(found) or "results/: every file is accounted for")
sys.exit(1 if found else 0)
