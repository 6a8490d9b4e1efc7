#!/usr/bin/env bash
# Install everything and run every test: Python (pytest), firmware (target build, host tests, fuzzers),
# robot-server (C++ build, GoogleTest), and a smoke pass of every Python fuzz harness (1,000 inputs each). Exits non-zero if any part fails.
set -uo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --all || { echo "install failed"; exit 1; }
.venv/bin/python -m pip install -q -e ".[test,icp,cluster]" || { echo "install of the cluster extra (Ray, Optuna) failed"; exit 1; }
status=0
results=()
run() {  # run NAME CMD...: record pass/fail of one part
  local name=$1; shift
  echo; echo "==================== $name"
  if "$@"; then results+=("$name: ok"); else results+=("$name: FAILED"); status=1; fi
}
[ -f firmware/test.sh ] && run firmware bash firmware/test.sh
[ -f robot-server/test.sh ] && run robot-server bash robot-server/test.sh
run python .venv/bin/python -m pytest -q -p no:cacheprovider
run fuzz-smoke bash scripts/fuzz.sh --smoke
echo; echo "==================== summary"
printf '%s\n' "${results[@]}"
exit $status
