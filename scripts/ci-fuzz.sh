#!/usr/bin/env bash
# CI fuzz stage (issue #9, docs/reliability_fuzzing.md): builds the libFuzzer targets of
# tests/fuzz with Debian's clang (-fsanitize=fuzzer,address,undefined), makes the seed
# corpus, runs every target for a fixed number of runs from a fixed seed over the corpus
# (so a red CI run replays exactly: same seeds, same runs, same findings) and fails on any
# finding (crash, sanitizer report, undocumented exception, broken invariant, timeout, out
# of memory, leak).
# Finding files are kept in $BUILD/findings/, logs in $BUILD/fuzz_logs/, the summary in
# $BUILD/fuzz_summary.txt.
#
# Environment: FUZZ_SEED (default 1), FUZZ_RUNS_SCALE (multiplies every target's run count,
# default 1), FUZZ_SECONDS (a long random campaign instead: that many seconds per target, a
# random seed unless FUZZ_SEED is given; for landing a reader change, not the gate),
# FUZZ_TARGETS (space-separated subset), FUZZ_BUILD_DIR (default build-fuzz), FUZZ_TMPDIR
# (default /dev/shm when writable).
set -euo pipefail
cd "$(dirname "$0")/.."

# clang and libclang-rt-14-dev (libFuzzer + sanitizer runtimes), only for this stage.
CHANGEDET_WITH_CLANG=1 bash scripts/install-deps.sh

BUILD=${FUZZ_BUILD_DIR:-build-fuzz}
FUZZ_SECONDS=${FUZZ_SECONDS:-}
FUZZ_SEED=${FUZZ_SEED:-$([ -n "$FUZZ_SECONDS" ] && echo 0 || echo 1)}
FUZZ_RUNS_SCALE=${FUZZ_RUNS_SCALE:-1}
# Runs per target: about 40 s each on a CI machine (2 cores), measured from 60-s campaigns.
runs_of() {
  case "$1" in
    map_file) echo 100000 ;;
    map_sections) echo 30000 ;;
    map_load) echo 4000 ;;
    json) echo 800000 ;;
    tasks) echo 500000 ;;
    sequence) echo 20000 ;;
    options) echo 350000 ;;
    bag) echo 17000 ;;
    mcap) echo 25000 ;;
    db3) echo 12000 ;;
    vocabulary_file) echo 200000 ;;
    *) echo 10000 ;;
  esac
}
read -r -a targets <<< "${FUZZ_TARGETS:-map_file map_sections map_load json tasks sequence options bag mcap db3 vocabulary_file}"

mkdir -p "$BUILD"
if ! cmake -S . -B "$BUILD" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
       -DCHANGEDET_BUILD_FUZZERS=ON -DCHANGEDET_BUILD_TESTS=OFF -DCHANGEDET_BUILD_PYTHON=OFF \
       >"$BUILD/configure.log" 2>&1; then
  tail -n 30 "$BUILD/configure.log" >&2
  echo "ci-fuzz: configuring $BUILD failed" >&2
  exit 1
fi
if ! cmake --build "$BUILD" -j2 --target changedet_fuzzers >"$BUILD/build.log" 2>&1; then
  grep -E "error|Error" "$BUILD/build.log" | head -n 30 >&2 || true
  echo "ci-fuzz: building the fuzz targets failed (log: $BUILD/build.log)" >&2
  exit 1
fi

# The targets write their inputs into a private folder under TMPDIR: tmpfs when there is
# one (map saves fsync; on a disk that costs a third of the executions).
if [ -z "${FUZZ_TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ]; then FUZZ_TMPDIR=/dev/shm; fi
export TMPDIR=${FUZZ_TMPDIR:-${TMPDIR:-/tmp}}

# The project's own seeds: a small simulated map, tasks.json, dataset text files, options.
export ASAN_OPTIONS=detect_leaks=1
export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
"$BUILD/tests/fuzz/fuzz_make_corpus" "$BUILD/fuzz_seeds" >/dev/null

dict_of() {
  case "$1" in
    map_*) echo tests/fuzz/dict/map.dict ;;
    *) echo "tests/fuzz/dict/$1.dict" ;;
  esac
}

mkdir -p "$BUILD/findings" "$BUILD/fuzz_logs"
: >"$BUILD/fuzz_summary.txt"
failed=0
for t in "${targets[@]}"; do
  exe="$BUILD/tests/fuzz/fuzz_$t"
  if [ ! -x "$exe" ]; then
    echo "ci-fuzz: no fuzz target '$t' ($exe)" >&2
    exit 2
  fi
  corpus="$BUILD/fuzz_corpus/$t"
  mkdir -p "$corpus"
  rm -f "$BUILD/findings/$t-"*
  dirs=("$corpus")
  for d in "$BUILD/fuzz_seeds/$t" "tests/fuzz/corpus/$t" "tests/fuzz/regressions/$t"; do
    [ -d "$d" ] && dirs+=("$d")
  done
  if [ -n "$FUZZ_SECONDS" ]; then
    budget=(-max_total_time="$FUZZ_SECONDS")
  else
    budget=(-runs=$(( $(runs_of "$t") * FUZZ_RUNS_SCALE )))
  fi
  args=("${budget[@]}" -seed="$FUZZ_SEED" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1
        -artifact_prefix="$BUILD/findings/$t-")
  dict=$(dict_of "$t")
  [ -f "$dict" ] && args+=(-dict="$dict")
  log="$BUILD/fuzz_logs/$t.log"
  set +e
  "$exe" "${args[@]}" "${dirs[@]}" >"$log" 2>&1
  rc=$?
  set -e
  runs=$(sed -n 's/^Done \([0-9]*\) runs in \([0-9]*\) second.*/\1/p' "$log" | tail -n 1)
  secs=$(sed -n 's/^Done \([0-9]*\) runs in \([0-9]*\) second.*/\2/p' "$log" | tail -n 1)
  status=$(grep -E '^#[0-9]+.* cov: ' "$log" | tail -n 1 || true)
  cov=$(echo "$status" | sed -n 's/.* cov: \([0-9]*\).*/\1/p')
  corp=$(echo "$status" | sed -n 's/.* corp: \([0-9]*\).*/\1/p')
  findings=$(find "$BUILD/findings" -maxdepth 1 -name "$t-*" -type f | wc -l)
  line="fuzz $t: runs ${runs:-?} in ${secs:-?} s, coverage ${cov:-?} edges, corpus ${corp:-?} inputs, findings $findings, seed $FUZZ_SEED"
  if [ "$rc" -ne 0 ] || [ "$findings" -ne 0 ] || [ -z "$runs" ]; then
    failed=1
    line="$line (exit $rc; log $log)"
  fi
  echo "$line" | tee -a "$BUILD/fuzz_summary.txt"
  if [ "$rc" -ne 0 ] || [ "$findings" -ne 0 ]; then
    grep -E 'ERROR|SUMMARY|changedet fuzz finding|runtime error|Test unit written' "$log" | head -n 8 >&2 || true
    # CI keeps only its output, not build-fuzz/findings/: print each finding (up to 8 KiB)
    # as base64, so it can be replayed from the log (base64 -d > FILE).
    for f in "$BUILD/findings/$t-"*; do
      [ -f "$f" ] || continue
      bytes=$(stat -c %s "$f")
      if [ "$bytes" -le 8192 ]; then
        echo "ci-fuzz: $(basename "$f") ($bytes bytes), base64:" >&2
        base64 -w 76 "$f" >&2
        echo "ci-fuzz: end of $(basename "$f")" >&2
      else
        echo "ci-fuzz: $(basename "$f") is $bytes bytes (not printed)" >&2
      fi
    done
  fi
done

if [ "$failed" -ne 0 ]; then
  echo "ci-fuzz: FAILED: findings are in $BUILD/findings/ (replay one: $BUILD/tests/fuzz/fuzz_<target> FILE)" >&2
  exit 1
fi
if [ -n "$FUZZ_SECONDS" ]; then
  echo "ci-fuzz: ${#targets[@]} targets, ${FUZZ_SECONDS} s each (seed $FUZZ_SEED), no finding"
else
  echo "ci-fuzz: ${#targets[@]} targets, fixed runs from seed $FUZZ_SEED, no finding"
fi
