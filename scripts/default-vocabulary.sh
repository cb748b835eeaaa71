#!/usr/bin/env bash
# Trains changedet's default BoLCF vocabulary from data that needs no download:
#   - the simulator's streets at several seeds (320x240 — BoLCF resizes every image to 320 px
#     wide first — at 2 Hz, so 300 frames cover ~2.5 laps of a different town per seed),
#   - the KITTI mini sequences and Gardens Point mini images of ../shared/data, when present,
#   - the photos of Debian's opencv-doc (/usr/share/doc/opencv-doc/examples/data), when present.
# Usage: bash scripts/default-vocabulary.sh [OUT]          (default: build/default.vocab)
# Environment: BUILD_DIR (build), VOCAB_WORDS (262144: every training descriptor its own word), VOCAB_SEEDS ("2 3 4"; the demo is seed 1),
#   VOCAB_FRAMES (300 per seed), VOCAB_REAL (1: include ../shared/data; 0: simulator and
#   opencv-doc only, independent of the real-image evaluation sets), VOCAB_ENCODING (pq16; or uint8, float32, pq32),
#   VOCAB_WORK (where the training images are made: $BUILD/default_vocab_data).
# Maps built with `changedet map build --vocabulary OUT` reference the file (docs/bolcf.md).
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD_DIR:-build}
CLI="$BUILD/changedet"
OUT=${1:-$BUILD/default.vocab}
WORDS=${VOCAB_WORDS:-262144}
SEEDS=${VOCAB_SEEDS:-2 3 4}
FRAMES=${VOCAB_FRAMES:-300}
REAL=${VOCAB_REAL:-1}
ENCODING=${VOCAB_ENCODING:-pq16}
WORK=${VOCAB_WORK:-$BUILD/default_vocab_data}
SHARED=${VOCAB_SHARED:-../shared/data}
OPENCV_DOC=/usr/share/doc/opencv-doc/examples/data
[ -x "$CLI" ] || { echo "default-vocabulary: $CLI not found (build first: bash scripts/build.sh)" >&2; exit 1; }
mkdir -p "$WORK"
seqs=()

# A sequence folder of links to the given image files (in order), for `vocab train`.
link_folder() {  # dir files...
  local dir=$1
  shift
  rm -rf "$dir"
  mkdir -p "$dir/images"
  local i=0 f
  for f in "$@"; do
    ln -s "$(readlink -f "$f")" "$dir/images/$(printf '%06d' "$i").${f##*.}"
    i=$((i + 1))
  done
  echo "$i"
}

for seed in $SEEDS; do
  d="$WORK/sim_seed$seed"
  if [ ! -f "$d/DONE" ]; then
    rm -rf "$d"
    "$CLI" simulate --out "$d" --frames "$FRAMES" --fps 2 --size 320x240 --seed "$seed" --format jpg >/dev/null
    touch "$d/DONE"
  fi
  seqs+=("$d")
done
if [ "$REAL" = 1 ]; then
  for k in "$SHARED"/kitti-vo-mini/KITTI_sequence_*; do
    [ -d "$k" ] && seqs+=("$k")
  done
  if [ -d "$SHARED/gardenspoint-mini/ref" ]; then
    n=$(link_folder "$WORK/gardenspoint" "$SHARED"/gardenspoint-mini/ref/*.jpg "$SHARED"/gardenspoint-mini/query/*.jpg)
    [ "$n" -gt 0 ] && seqs+=("$WORK/gardenspoint")
  fi
fi
if [ -d "$OPENCV_DOC" ]; then
  # Photos only (no synthetic patterns, text or chessboards).
  photos=()
  for f in "$OPENCV_DOC"/*.jpg; do photos+=("$f"); done
  n=$(link_folder "$WORK/opencv_doc" "${photos[@]}")
  [ "$n" -gt 0 ] && seqs+=("$WORK/opencv_doc")
fi
list=$(IFS=,; echo "${seqs[*]}")
echo "default-vocabulary: training $WORDS words on ${#seqs[@]} sequences: $list"
"$CLI" vocab train --sequence "$list" --out "$OUT" --words "$WORDS" --encoding "$ENCODING"
