"""The lineage of a student that predates recorded lineages, from its ancestors' ``distill.json``.

Students written before issue 11 carry no ``lineage`` in ``student.pt``. Their ancestry (which
run's student each one started from) is stated in the results READMEs; what each generation
ran (distillation epochs and the kept epoch, SNN-aware fine-tuning epochs and whether keep-best
accepted them) is recorded in each run's ``distill.json``. This prints one line per generation
and the summary sentence, oldest first.

Run: ``python benchmarks/legacy_lineage.py results/snn_1agv_v3 results/snn_1agv_v5
results/snn_1agv_v6 results/snn_1agv_v8`` (the best 1-AGV student's chain: student 2 -> 4 -> 5 -> 7).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def generation(run: Path) -> dict:
    d = json.loads((run / "distill.json").read_text())
    out = {"run": str(run), "distill_epochs": len(d.get("history", [])), "kept_epoch": None}
    if d.get("history"):
        out["kept_epoch"] = d.get("best_epoch")
    tuned = d.get("snn_finetune")
    if tuned:
        out["snn_epochs"] = len(tuned.get("history", []))
        out["snn_kept"] = int(tuned.get("best_epoch", 0))  # 0: keep-best returned its input
        out["snn_accepted"] = out["snn_kept"] > 0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="oldest first")
    args = parser.parse_args()
    gens = [generation(r) for r in args.runs]
    accepted = 0
    for i, g in enumerate(gens):
        parts = []
        if g["distill_epochs"]:
            parts.append(
                f"{g['distill_epochs']} distillation epochs (kept epoch {g['kept_epoch']})"
            )
        if "snn_epochs" in g:
            verdict = (
                f"kept epoch {g['snn_kept']} (accepted)"
                if g["snn_accepted"]
                else "rejected by keep-best"
            )
            parts.append(f"{g['snn_epochs']} SNN-aware epoch(s), {verdict}")
            accepted += g["snn_kept"]
        origin = "from the teacher" if i == 0 else "from the previous student"
        print(f"{g['run']}: {origin}: " + "; ".join(parts))
    print(
        f"summary: {len(gens)} generations; {accepted} SNN-aware fine-tuning epoch(s) accepted "
        "in the chain" + (" (not plain hard-label distillation)" if accepted else "")
    )


if __name__ == "__main__":
    main()
