#!/usr/bin/env bash
# CI entry point for robot-server: configure (Ninja, RelWithDebInfo), build with -j2, run the
# unit tests through ctest, a short `robot-server --sim` smoke run, then the libFuzzer harness
# over the frame decoder and every message handler (clang, ASan + UBSan) for a fixed number of
# inputs (FUZZ_RUNS_SERVER, default 20000; zero findings required).  --build-only: stop after the
# build (the Python end-to-end tests use it when the binary is missing).  Exits non-zero on any
# failure.  Run from anywhere: bash robot-server/test.sh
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
echo "--- fuzz: fuzz_server (libFuzzer, ASan + UBSan), ${FUZZ_RUNS_SERVER:=20000} inputs"
cmake -S "$here" -B "$build/fuzz" -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DROBOT_FUZZ=ON \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
cmake --build "$build/fuzz" -j2 --target fuzz_server
rm -rf "$build/fuzz/corpus" && mkdir -p "$build/fuzz/corpus" && cp "$here"/fuzz/corpus/* "$build/fuzz/corpus/"
# -detect_leaks=0: the harness keeps one server and control loop across inputs (as the robot
# does), so memory held from one input to the next is state, not a leak; ASan and UBSan stay on.
"$build/fuzz/fuzz_server" -runs="$FUZZ_RUNS_SERVER" -seed=1 -max_len=2048 -detect_leaks=0 \
  -dict="$here/fuzz/server.dict" -artifact_prefix="$build/fuzz/" "$build/fuzz/corpus" 2>&1 | grep -E "DONE|^Done"
echo "robot-server: all checks passed"
