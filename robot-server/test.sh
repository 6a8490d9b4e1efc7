#!/usr/bin/env bash
# CI entry point for robot-server: configure (Ninja, RelWithDebInfo), build with -j2, run the
# unit tests through ctest, then a short `robot-server --sim` smoke run.  --build-only: stop
# after the build (the Python end-to-end tests use it when the binary is missing).  Exits non-zero on
# any failure.  Run from anywhere: bash robot-server/test.sh
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
build="$here/build"
cmake -S "$here" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo
cmake --build "$build" -j2
if [[ "${1:-}" == "--build-only" ]]; then exit 0; fi
(cd "$build" && ctest --output-on-failure -j2)
echo "--- smoke: robot-server --sim (hallway, accelerated time, left motor failure at 60 s)"
"$build/robot-server" --sim --fault motor_failure:left:60
"$build/robot-server" --sim | tee "$build/sim_smoke.txt"
grep -q "final pose error" "$build/sim_smoke.txt"
grep -q "faults detected: none" "$build/sim_smoke.txt"
echo "robot-server: all checks passed"
