#!/usr/bin/env bash
# Localization top-1 / top-10 and map bytes per vocabulary on each localization set (the
# docs/bolcf.md "Vocabulary files" table): for every dataset, a map is built with the
# vocabulary trained on the map's own frames (no --vocabulary, today's fallback) and with
# each given vocabulary file, then `changedet evaluate --map` runs the dataset's tasks.
# Usage: bash scripts/vocab-quality.sh OUT_DIR NAME=DATASET_DIR... -- LABEL=VOCAB_FILE...
# Prints one line per (dataset, vocabulary): top1 top10 map_bytes vocabulary_bytes.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${BUILD_DIR:-build}
CLI="$BUILD/changedet"
OUT=$1
shift
sets=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do sets+=("$1"); shift; done
[ $# -gt 0 ] && shift
vocabs=("map=")
for v in "$@"; do vocabs+=("$v"); done
mkdir -p "$OUT"
printf '%-14s %-12s %6s %6s %12s %12s\n' set vocabulary top1 top10 map_bytes vocab_bytes
for s in "${sets[@]}"; do
  name=${s%%=*}
  data=${s#*=}
  for v in "${vocabs[@]}"; do
    label=${v%%=*}
    file=${v#*=}
    map="$OUT/${name}_$label/route.map"
    mkdir -p "$(dirname "$map")"
    if [ -n "$file" ]; then
      cp "$file" "$(dirname "$map")/"
      "$CLI" map build --sequence "$data" --out "$map" --vocabulary "$(dirname "$map")/$(basename "$file")" \
        >"$map.log" 2>&1
    else
      "$CLI" map build --sequence "$data" --out "$map" >"$map.log" 2>&1
    fi
    "$CLI" map info "$map" --json "$map.info.json" >/dev/null
    "$CLI" evaluate --dataset "$data" --map "$map" --json "$map.eval.json" >/dev/null 2>"$map.eval.log"
    /usr/bin/python3 - "$map.eval.json" "$map.info.json" "$name" "$label" <<'PY'
import json, sys
e = json.load(open(sys.argv[1])); i = json.load(open(sys.argv[2]))
loc = e["localization"]
print(f'{sys.argv[3]:<14} {sys.argv[4]:<12} {loc["top1"]:6.3f} {loc["top10"]:6.3f} {i["bytes"]:12d} {i.get("vocabulary_bytes", 0):12d}')
PY
  done
done
