#!/usr/bin/env bash
# Install what sonarslam needs on a Debian machine: Debian packages, a venv in .venv, the package.
#   bash scripts/install.sh          the package alone (what `sonarslam demo` and `sonarslam map` need)
#   bash scripts/install.sh --all    also the test and ICP extras ([test,icp]: pytest, evo, open3d,
#                                    kiss-icp) and the C/C++ toolchains for firmware/ and robot-server/ tests
set -euo pipefail
cd "$(dirname "$0")/.."
all=0; [ "${1:-}" = "--all" ] && all=1

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
pkgs=(python3 python3-venv python3-pip libgomp1)
if [ $all -eq 1 ]; then
  pkgs+=(libusb-1.0-0                                                       # open3d (the icp extra) loads it at import
         build-essential cmake ninja-build
         gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi   # firmware target build
         libcmocka-dev clang libclang-rt-14-dev                             # firmware host tests, libFuzzer
         libgtest-dev libcomedi-dev nlohmann-json3-dev)                     # robot-server tests, ComediHal, protocol JSON
fi
missing=()
for p in "${pkgs[@]}"; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  echo "== apt-get install ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "== creating .venv with $($PY --version)"
  $PY -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
extras=""; [ $all -eq 1 ] && extras="[test,icp]"
echo "== pip install -e .$extras"
.venv/bin/python -m pip install -q -e ".$extras"
