#!/usr/bin/env python3
"""The "before and after" table of docs/quality.md: the default scorer of one quality run
(QUALITY_DIR/<set>.json) against the same build with the scorer's newer parts switched off
(QUALITY_DIR/before/<set>.json, made by `BEFORE=1 bash scripts/quality.sh`), on the same maps,
localization and points; and issue #14's target per set for both."""
import json
import pathlib
import sys


def main(folder):
    folder = pathlib.Path(folder)
    before_dir = folder / "before"
    rows = []
    for path in sorted(folder.glob("*.json")):
        before = before_dir / path.name
        if not before.exists():
            continue
        now, was = json.loads(path.read_text()), json.loads(before.read_text())
        if "scorers" not in now or "scorers" not in was:
            continue
        rows.append((path.stem, now, was))
    if not rows:
        print(f"quality_compare: no pairs of {folder}/<set>.json and {before_dir}/<set>.json", file=sys.stderr)
        return 1
    print("| set | IAIR / ideal | before | best other | halves the excess (before) | AUC | before | AP30 | before "
          "| AP50 | before | ms | before |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    met = met_before = 0
    for name, now, was in rows:
        v, w = now["scorers"][0], was["scorers"][0]
        others = [r for r in now["scorers"][1:] if r["available"] and r["name"] != "random"]
        best = min(r["iair_over_ideal"] for r in others)
        halves = v["iair_over_ideal"] - 1 <= 0.5 * (best - 1)
        halves_before = w["iair_over_ideal"] - 1 <= 0.5 * (best - 1)
        met += halves
        met_before += halves_before
        print(f"| {name} | {v['iair_over_ideal']:.2f} | {w['iair_over_ideal']:.2f} | {best:.2f} | "
              f"{'yes' if halves else 'no'} ({'yes' if halves_before else 'no'}) | {v['auc']:.3f} | {w['auc']:.3f} | "
              f"{v['ap30']:.3f} | {w['ap30']:.3f} | {v['ap50']:.3f} | {w['ap50']:.3f} | {v['ms']:.0f} | {w['ms']:.0f} |")
    print()
    print(f"Halves the best other scorer's excess over ideal: {met} of {len(rows)} sets ({met_before} before).")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/changedet_quality"))
