#!/usr/bin/env bash
# The README's demo command: install missing packages, build, run the most complete pipeline.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
BUILD=${BUILD_DIR:-build}
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 >/dev/null
cmake --build "$BUILD" -j2
OUT=${DEMO_DIR:-demo}
mkdir -p "$OUT"
./"$BUILD"/changedet --version
echo "demo: the pipeline grows with each component; see README.md" >&2
