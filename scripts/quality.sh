#!/usr/bin/env bash
# The measurements of docs/quality.md: every dataset through `changedet evaluate` with every
# scorer, in one run per dataset (same localization, same points). Writes
# QUALITY_DIR/<set>.json (default /tmp/changedet_quality) and prints the table
# (scripts/quality_table.py). Datasets that already exist in QUALITY_DIR are reused (the
# simulator is deterministic for a seed); maps are rebuilt unless REUSE_MAPS=1.
#   bash scripts/quality.sh            # all sets (about an hour on 2 cores)
#   SETS="pair640_s1 sbi_HighwayI" bash scripts/quality.sh
#   BEFORE=1 bash scripts/quality.sh   # also the "before and after" table (twice the evaluations)
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD_DIR:-build}
CLI=${CHANGEDET_CLI:-$PWD/$BUILD/changedet}
OUT=${QUALITY_DIR:-/tmp/changedet_quality}
SHARED=${CHANGEDET_SHARED_DATA_DIR:-$PWD/../shared/data}
PY=/usr/bin/python3
mkdir -p "$OUT"
FEATURE_SCORERS=paper,paper_noprior,random,flow_difference

simulated() {  # name simulate-args...
  local name=$1; shift
  [ -f "$OUT/$name/tasks.json" ] || "$CLI" simulate --out "$OUT/$name" "$@" --format jpg >/dev/null
}
evaluate() {  # name scorers [map build --set value]
  local name=$1 scorers=$2 set=${3:-}
  if [ "${REUSE_MAPS:-0}" != 1 ] || [ ! -f "$OUT/$name.map" ]; then
    "$CLI" map build --sequence "$OUT/$name" --out "$OUT/$name.map" ${set:+--set "$set"} >/dev/null 2>"$OUT/$name.map.log"
  fi
  "$CLI" evaluate --dataset "$OUT/$name" --map "$OUT/$name.map" --scorers "$scorers" \
    --json "$OUT/$name.json" >"$OUT/$name.txt" 2>/dev/null
  echo "quality: $name done"
}

ALL="pair640_s1 pair640_s2 pair640_s3 pair1024_s1 pair1024_s2 pair1024_s3 loop640_s1 loop640_s23 loop1024_s1
     sbi_HighwayI sbi_HighwayII sbi_CaVignal pasted_kitti1 pasted_kitti2 pasted_gardenspoint"
for set in ${SETS:-$ALL}; do
  case $set in
    pair640_s*)  simulated "$set" --mode pair --frames 500 --size 640x480 --seed "${set##*_s}"
                 evaluate "$set" "$FEATURE_SCORERS" ;;
    pair1024_s*) simulated "$set" --mode pair --frames 400 --size 1024x768 --seed "${set##*_s}"
                 evaluate "$set" "$FEATURE_SCORERS" ;;
    loop640_s*)  simulated "$set" --frames 1400 --fps 10 --size 640x480 --seed "${set##*_s}"
                 evaluate "$set" "$FEATURE_SCORERS" ;;
    loop1024_s*) simulated "$set" --frames 1400 --fps 10 --size 1024x768 --seed "${set##*_s}"
                 evaluate "$set" "$FEATURE_SCORERS" ;;
    sbi_*)       if [ ! -d "$SHARED/sbi2015-mini" ]; then echo "quality: skip $set ($SHARED/sbi2015-mini absent)"; continue; fi
                 [ -f "$OUT/$set/tasks.json" ] || $PY scripts/datasets/make_sbi2015.py "$SHARED/sbi2015-mini/${set#sbi_}" "$OUT/$set" >/dev/null
                 # 22-26 map frames, every one a keyframe (the map is short; its frames are the references)
                 evaluate "$set" "$FEATURE_SCORERS,median_background" keyframe_step=1 ;;
    pasted_kitti*) if [ ! -d "$SHARED/kitti-vo-mini" ]; then echo "quality: skip $set ($SHARED/kitti-vo-mini absent)"; continue; fi
                 [ -f "$OUT/pasted_kitti/kitti_seq${set#pasted_kitti}/tasks.json" ] ||
                   $PY scripts/datasets/make_pasted.py --out "$OUT/pasted_kitti" --source kitti --seed 1 --shared "$SHARED" --force >/dev/null
                 rm -rf "$OUT/$set"; ln -s "$OUT/pasted_kitti/kitti_seq${set#pasted_kitti}" "$OUT/$set"
                 evaluate "$set" "$FEATURE_SCORERS" ;;
    pasted_gardenspoint) if [ ! -d "$SHARED/gardenspoint-mini" ]; then echo "quality: skip $set ($SHARED/gardenspoint-mini absent)"; continue; fi
                 [ -f "$OUT/$set/tasks.json" ] ||
                   $PY scripts/datasets/make_pasted.py --out "$OUT/$set" --source gardenspoint --seed 1 --shared "$SHARED" >/dev/null
                 # the 10 map frames are 10 different places, not a video: every one is a keyframe
                 evaluate "$set" "$FEATURE_SCORERS" keyframe_step=1 ;;
    *) echo "quality: unknown set $set" >&2; exit 2 ;;
  esac
done
$PY scripts/quality_table.py "$OUT"
# BEFORE=1: the same build with the default scorer's newer parts off (chance correction,
# registered reference images), on the same maps, into $OUT/before; then the comparison.
if [ "${BEFORE:-0}" = 1 ]; then
  mkdir -p "$OUT/before"
  for set in ${SETS:-$ALL}; do
    [ -f "$OUT/$set.json" ] || continue
    scorers=$FEATURE_SCORERS; case $set in sbi_*) scorers=$scorers,median_background ;; esac
    "$CLI" evaluate --dataset "$OUT/$set" --map "$OUT/$set.map" --scorers "$scorers" \
      --set verified_chance_correction=0,registered_enabled=0 --json "$OUT/before/$set.json" >"$OUT/before/$set.txt" 2>/dev/null
    echo "quality: $set before done"
  done
  $PY scripts/quality_compare.py "$OUT"
fi
