#!/usr/bin/env bash
# The README's demo command: install what is missing, build, then run the whole pipeline on a
# simulated route: simulate -> map build -> detect (overlay) -> evaluate (JSON, plot, report).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/build.sh
BUILD=${BUILD_DIR:-build}
OUT=${DEMO_DIR:-demo}
FRAMES=${DEMO_FRAMES:-1400}
FPS=${DEMO_FPS:-10}
SIZE=${DEMO_SIZE:-640x480}
CLI="$BUILD/changedet"
mkdir -p "$OUT"
start=$(date +%s)

echo "== 1/4 simulate a ${FRAMES}-frame route at ${SIZE}, ${FPS} Hz (ground truth: poses, objects, change boxes)"
"$CLI" simulate --out "$OUT/dataset" --frames "$FRAMES" --fps "$FPS" --size "$SIZE" --seed 1 --format jpg
echo "== 2/4 build the view-sequence map (BoLCF words from the default vocabulary, made once by scripts/default-vocabulary.sh)"
VOCAB=${DEMO_VOCABULARY:-$BUILD/default.vocab}
[ -f "$VOCAB" ] || BUILD_DIR="$BUILD" bash scripts/default-vocabulary.sh "$VOCAB"
# The map references the vocabulary by hash and file name: keep a copy beside it.
cp "$VOCAB" "$OUT/default.vocab"
"$CLI" map build --sequence "$OUT/dataset" --out "$OUT/route.map" --vocabulary "$OUT/default.vocab"
"$CLI" map info "$OUT/route.map" --json "$OUT/map_info.json"
echo "== 3/4 detect changes in the first task's query (its +-exclusion frames are left out)"
"$CLI" detect --map "$OUT/route.map" --tasks "$OUT/dataset/tasks.json" --task 0 \
  --json "$OUT/detect.json" --overlay "$OUT/overlay.png"
echo "== 4/4 evaluate every task (the paper's protocol)"
"$CLI" evaluate --dataset "$OUT/dataset" --map "$OUT/route.map" --sweep-r 1,2,3,5,10 --json "$OUT/evaluate.json"
/usr/bin/python3 examples/python/demo_report.py "$OUT" "$(( $(date +%s) - start ))"
echo "demo: wrote $OUT/overlay.png, $OUT/evaluate.json, $OUT/iair_vs_r.png and $OUT/report.md"
