#!/usr/bin/env bash
# Installs missing Debian packages, configures with Debian's Python and builds with -j2.
# Used by test.sh and demo.sh; BUILD_DIR (default build) picks the tree.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
BUILD=${BUILD_DIR:-build}
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 >/dev/null
cmake --build "$BUILD" -j2
