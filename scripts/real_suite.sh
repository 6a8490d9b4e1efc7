#!/usr/bin/env bash
# Run the built-in `real` suite (Freiburg logs through the pioneer-front8 virtual ring + the real sonar/ToF
# logs) and print the README's relation-error table next to the published figures.
#   scripts/real_suite.sh [REPORT_DIR] [more bench_compare.py options]
# Datasets: ../shared/datasets or $SONARSLAM_DATASETS (absent logs are skipped, with a message).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-real-report}"
shift || true
py="${PYTHON:-$here/.venv/bin/python}"
start=$(date +%s)
"$py" "$here/benchmarks/bench_compare.py" --suite real -o "$out" "$@"
echo "wall time: $(( $(date +%s) - start )) s; report: $out/index.html"
