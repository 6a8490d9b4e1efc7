#!/usr/bin/env bash
# Install and run the demo on a fresh Debian machine: simulate the thesis hallway, map it with every
# back-end, evaluate, print a table. Output in demo-out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/sonarslam demo -o demo-out "$@"
