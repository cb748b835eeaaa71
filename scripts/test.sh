#!/usr/bin/env bash
# The README's test command: install missing packages, build, run every test (C++ and Python).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/build.sh
BUILD=${BUILD_DIR:-build}
ctest --test-dir "$BUILD" --output-on-failure -j2 "$@"
