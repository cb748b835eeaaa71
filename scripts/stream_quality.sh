#!/usr/bin/env bash
# The measurements of docs/localization.md: the online detector (`changedet evaluate
# --stream`, `detect --stream`) against single-frame localization, in one run per dataset.
#  - simulated pairs and loops (datasets and maps of scripts/quality.sh, made here when absent):
#    localization along the whole query traversal, 20 kidnaps, and the tasks with references
#    from the stream next to single-frame references;
#  - KITTI mini sequence 1 against a map of itself, each frame's +-2 neighbours left out;
#  - Gardens Point mini: the day walk as a stream against a map of the 10 night frames
#    (ground truth: day i shows night i's place).
# Writes QUALITY_DIR/stream_<set>.json (default /tmp/changedet_quality) and prints the table.
#   bash scripts/stream_quality.sh               # all sets (about 25 minutes on 2 cores)
#   SETS="pair1024_s1 kitti1" bash scripts/stream_quality.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD_DIR:-build}
CLI=${CHANGEDET_CLI:-$PWD/$BUILD/changedet}
OUT=${QUALITY_DIR:-/tmp/changedet_quality}
SHARED=${CHANGEDET_SHARED_DATA_DIR:-$PWD/../shared/data}
PY=/usr/bin/python3
export PYTHONPATH=$PWD/$BUILD/python${PYTHONPATH:+:$PYTHONPATH}
mkdir -p "$OUT"
SETS=${SETS:-"pair1024_s1 pair640_s1 loop640_s1 kitti1 gardenspoint"}

for set in $SETS; do
  case "$set" in
    pair1024_s*|pair640_s*|loop640_s*)
      if [ ! -f "$OUT/$set.map" ]; then SETS=$set REUSE_MAPS=1 bash scripts/quality.sh >/dev/null; fi
      "$CLI" evaluate --dataset "$OUT/$set" --map "$OUT/$set.map" --stream --json "$OUT/stream_$set.json" \
        >"$OUT/stream_$set.txt" 2>/dev/null ;;
    kitti1)
      if [ ! -d "$SHARED/kitti-vo-mini" ]; then echo "stream_quality: skip $set ($SHARED/kitti-vo-mini absent)"; continue; fi
      mkdir -p "$OUT/kitti1"
      for f in image_l poses.txt calib.txt; do ln -sfn "$SHARED/kitti-vo-mini/KITTI_sequence_1/$f" "$OUT/kitti1/$f"; done
      echo '{"exclusion": 2, "tasks": []}' >"$OUT/kitti1_exclusion2.json"
      "$CLI" map build --sequence "$OUT/kitti1" --out "$OUT/kitti1.map" --set keyframe_step=1 >/dev/null 2>&1
      $PY - "$OUT" <<'PYEOF'
import json, sys
import changedet as cd
out = sys.argv[1]
det = cd.ChangeDetector.load(f"{out}/kitti1.map")
o = cd.StreamEvaluationOptions()
o.run_tasks = False
r = cd.evaluate_stream(det, f"{out}/kitti1", f"{out}/kitti1_exclusion2.json", o)
json.dump({"stream": {"localization": r["localization"]}}, open(f"{out}/stream_kitti1.json", "w"), indent=1)
PYEOF
      ;;
    gardenspoint)
      if [ ! -d "$SHARED/gardenspoint-mini" ]; then echo "stream_quality: skip $set ($SHARED/gardenspoint-mini absent)"; continue; fi
      for side in ref query; do
        mkdir -p "$OUT/gp_$side/images"
        for i in $(seq 0 9); do cp "$SHARED/gardenspoint-mini/$side/$i.jpg" "$OUT/gp_$side/images/$(printf %06d "$i").jpg"; done
      done
      "$CLI" map build --sequence "$OUT/gp_ref" --out "$OUT/gp_night.map" --set keyframe_step=1 >/dev/null 2>&1
      "$CLI" detect --map "$OUT/gp_night.map" --stream "$OUT/gp_query" --json-lines "$OUT/stream_gardenspoint.jsonl" \
        --localize-only >/dev/null
      $PY - "$OUT" <<'PYEOF'
import json, sys
out = sys.argv[1]
lines = [json.loads(l) for l in open(f"{out}/stream_gardenspoint.jsonl")]
top1 = sum(l["localization"][0]["frame"] == l["index"] for l in lines)
single = sum(l["single_frame"][0]["frame"] == l["index"] for l in lines)
single5 = sum(l["index"] in [x["frame"] for x in l["single_frame"][:5]] for l in lines)
late = sum(l["localization"][0]["frame"] == l["index"] for l in lines if l["index"] >= 3)
json.dump({"stream": {"localization": {"traversal": "gardenspoint day walk vs 10 night frames", "frames": len(lines),
           "localizable": len(lines), "top1": top1 / len(lines), "top1_single_frame": single / len(lines),
           "top5_single_frame": single5 / len(lines), "top1_from_fourth_frame": late / 7,
           "answers": [l["localization"][0]["frame"] for l in lines],
           "single_frame_answers": [l["single_frame"][0]["frame"] for l in lines]}}},
          open(f"{out}/stream_gardenspoint.json", "w"), indent=1)
PYEOF
      ;;
    *) echo "stream_quality: unknown set $set" >&2; exit 2 ;;
  esac
  echo "stream_quality: $set done"
done

$PY - "$OUT" $SETS <<'PYEOF'
import json, math, os, sys
out, sets = sys.argv[1], sys.argv[2:]
def f(v, d=3):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else (f"{v:.{d}f}" if isinstance(v, float) else str(v))
print("| set | frames | stream top-1 | single-frame top-1 | median error stream / single (m) | kidnaps relocalized ≤ 5 frames | median / worst frames | filter ms/frame |")
print("|---|---|---|---|---|---|---|---|")
for s in sets:
    p = f"{out}/stream_{s}.json"
    if not os.path.exists(p):
        continue
    l = json.load(open(p))["stream"]["localization"]
    k = l.get("kidnap", {})
    kid = f"{k['relocalized_within']}/{k['trials']}" if k.get("trials") else "–"
    print(f"| {s} | {l['frames']} | {f(l['top1'])} | {f(l['top1_single_frame'])} | "
          f"{f(l.get('median_error_m'), 2)} / {f(l.get('median_error_single_frame_m'), 2)} | {kid} | "
          f"{f(k.get('median_frames'), 1)} / {f(k.get('worst_frames'))} | {f(l.get('ms_per_frame', {}).get('filter'), 2)} |")
print()
print("| set | references | scorer | IAIR / ideal | AUC | AP30 | AP50 | paper scorer IAIR |")
print("|---|---|---|---|---|---|---|---|")
for s in sets:
    p = f"{out}/stream_{s}.json"
    if not os.path.exists(p):
        continue
    j = json.load(open(p))
    if "changes" not in j["stream"]:
        continue
    c = j["stream"]["changes"]
    for name, r in (("single frame", j), (f"stream ({j['stream']['warmup_frames']} frames before)", c)):
        print(f"| {s} | {name} | {r['scorer']} | {f(r['iair'] / r['iair_ideal'])} | {f(r['auc'])} | {f(r['ap30'])} | "
              f"{f(r['ap50'])} | {f(r['iair_paper'], 1)} |")
PYEOF
