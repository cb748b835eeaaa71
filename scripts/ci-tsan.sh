#!/usr/bin/env bash
# ThreadSanitizer: many threads querying one loaded map (tests/cpp/test_concurrency.cpp) in a
# -fsanitize=thread tree (build-tsan, -O1 -g, no Python); any report fails the run.
#
# OpenCV runs parallel_for_ on TBB, which is not instrumented: TSan cannot see TBB's
# hand-over between a caller and its workers and reports it as races on the loop's data (see
# docs/reliability.md, "Concurrency"). CHANGEDET_OPENCV_THREADS=1 makes the test call
# cv::setNumThreads(1): every parallel_for_ body then runs in its calling thread, the only
# threads are the test's own, and TSan sees all of their synchronisation.
# .ci/run makes the reliability table of docs/reliability.md after the fuzz stage.
#
# Environment: BUILD_DIR (default build) is the Release tree whose cached simulated map the
# test reuses (made by its own test run if absent); TSAN_BUILD_DIR (default build-tsan).
set -euo pipefail
cd "$(dirname "$0")/.."
REL=${BUILD_DIR:-build}
TSAN=${TSAN_BUILD_DIR:-build-tsan}

cmake -S . -B "$TSAN" -DCMAKE_BUILD_TYPE=TSan -DCMAKE_CXX_FLAGS_TSAN="-O1 -g" \
      -DCHANGEDET_SANITIZE=thread -DCHANGEDET_BUILD_PYTHON=OFF >/dev/null
cmake --build "$TSAN" -j2 --target test_concurrency

# The simulated loop and its map: rendering and building them instrumented would take far
# longer than the test, so the Release tree makes them (its own test_concurrency run, which
# also checks the serial/parallel equality without TSan) and the TSan tree loads them.
if [ -x "$REL/tests/test_concurrency" ]; then
  "$REL/tests/test_concurrency" >/dev/null
  export CHANGEDET_FACADE_SHARED_DIR="$PWD/$REL/test_tmp/facade_shared"
fi

export CHANGEDET_OPENCV_THREADS=1
export TSAN_OPTIONS="halt_on_error=1 abort_on_error=0 exitcode=66 second_deadlock_stack=1 history_size=4 suppressions=$PWD/tests/tsan.supp"
ctest --test-dir "$TSAN" --output-on-failure -R '^concurrency:'
