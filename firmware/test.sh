#!/usr/bin/env bash
# The one entry point CI calls: bash firmware/test.sh (from anywhere).
#  1. target build for the LPC2148 (make), with the 16 kB flash / 4 kB RAM budget check
#  2. host build against the register stand-in (clang, ASan + UBSan) and the cmocka tests via CTest
#  3. the libFuzzer harnesses for a fixed number of inputs each (zero findings required)
# Exits non-zero on any failure. Build output under firmware/build/ (git-ignored).
set -euo pipefail
cd "$(dirname "$0")"
JOBS="${JOBS:-2}"
FUZZ_RUNS_PACKET="${FUZZ_RUNS_PACKET:-600000}"
FUZZ_RUNS_NMEA="${FUZZ_RUNS_NMEA:-1000000}"

echo "== firmware: target build (arm-none-eabi-gcc)"
make -j"$JOBS"
# the build options must fit the budget too
make -s clean >/dev/null
make -s -j"$JOBS" PACKET_FORM=thesis SEQ_MODE=constant ACCEL=1 size
make -s clean >/dev/null
make -j"$JOBS" >/dev/null
ls -l build/target/sonar_board.elf build/target/sonar_board.hex build/target/sonar_board.bin

echo "== firmware: host build + cmocka tests (clang, ASan + UBSan)"
cmake -S . -B build/host -DCMAKE_C_COMPILER=clang -DFIRMWARE_SANITIZE=ON -DFIRMWARE_FUZZ=ON >/dev/null
cmake --build build/host -j"$JOBS"
ctest --test-dir build/host --output-on-failure

echo "== firmware: fuzzing (libFuzzer, ASan + UBSan)"
for f in fuzz_packet fuzz_nmea; do
  [ -x "build/host/$f" ] || { echo "missing build/host/$f (clang with libFuzzer needed)"; exit 1; }
done
rm -rf build/fuzz && mkdir -p build/fuzz/corpus_packet build/fuzz/corpus_nmea
cp fuzz/corpus_nmea/* build/fuzz/corpus_nmea/
python3 - <<'PY'
import json, pathlib
d = json.load(open("../spec/packet_vectors.json", encoding="utf-8"))
out = pathlib.Path("build/fuzz/corpus_packet")
for v in d["packets"] + d["streams"]:
    (out / v["name"]).write_bytes(v["bytes"].encode("latin-1"))
PY
build/host/fuzz_packet -runs="$FUZZ_RUNS_PACKET" -seed=1 -max_len=256 build/fuzz/corpus_packet 2>&1 | tail -n 3
build/host/fuzz_nmea -runs="$FUZZ_RUNS_NMEA" -seed=1 -max_len=128 build/fuzz/corpus_nmea 2>&1 | tail -n 3
echo "== firmware: all passed"
