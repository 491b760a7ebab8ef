# Sourced by paper_cl_runs.sh and algo_compare_runs.sh (not run on its own).
# reached <run dir> <frames>: true if the run's summary.json says it finished (not interrupted)
# with at least <frames> frames, so a resumable sweep skips it.
reached() {
  python -c 'import json, sys
try:
    s = json.load(open(sys.argv[1]))
except FileNotFoundError:
    sys.exit(1)
sys.exit(0 if not s.get("interrupted") and s["frames"] >= int(sys.argv[2]) else 1)' "$1/summary.json" "$2"
}
