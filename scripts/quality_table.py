#!/usr/bin/env python3
"""The table of docs/quality.md from the `changedet evaluate --scorers` JSON files of one
quality run (scripts/quality.sh): one row per dataset x scorer, QUALITY.md's measures, and
per dataset whether the default scorer meets issue #14's target (its excess over the ideal
IAIR at most half the best other scorer's)."""
import json
import math
import pathlib
import sys


def fmt(v, digits=3):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def main(folder):
    rows = []
    for path in sorted(pathlib.Path(folder).glob("*.json")):
        ev = json.loads(path.read_text())
        if "scorers" not in ev:
            continue
        rows.append((path.stem, ev))
    if not rows:
        print(f"quality_table: no evaluate JSON in {folder}", file=sys.stderr)
        return 1
    print("| set | boxes | ideal | scorer | IAIR | IAIR / ideal | median box rank | AUC | AP30 | AP50 | best F1 | ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    verdicts = []
    for name, ev in rows:
        ideal = ev["iair_ideal"]
        for row in ev["scorers"]:
            if not row["available"]:
                print(f"| {name} | {ev['boxes']} | {fmt(ideal, 1)} | {row['name']} | n/a: {row.get('note', '')} |||||||")
                continue
            print(f"| {name} | {ev['boxes']} | {fmt(ideal, 1)} | {row['name']} | {fmt(row['iair'], 1)} | "
                  f"{fmt(row['iair_over_ideal'], 2)} | {fmt(row['median_box_rank'], 0)} | {fmt(row['auc'])} | "
                  f"{fmt(row['ap30'])} | {fmt(row['ap50'])} | {fmt(row['best_f1'])} | {fmt(row['ms'], 1)} |")
        own = ev["scorers"][0]
        others = [r for r in ev["scorers"][1:] if r["available"] and r["name"] != "random"]
        if others and own["iair_over_ideal"] is not None:
            best = min(others, key=lambda r: r["iair_over_ideal"])
            ok = own["iair_over_ideal"] - 1 <= 0.5 * (best["iair_over_ideal"] - 1)
            best_auc = max(others, key=lambda r: r["auc"] or 0)
            verdicts.append(f"- {name}: {own['name']} {own['iair_over_ideal']:.2f}x ideal vs best other "
                            f"{best['name']} {best['iair_over_ideal']:.2f}x: halves the excess: "
                            f"{'yes' if ok else 'no'}; AUC {own['auc']:.3f} vs best other {best_auc['auc']:.3f} "
                            f"({best_auc['name']})")
    print()
    print("\n".join(verdicts))
    calibrated = [(name, ev) for name, ev in rows if ev.get("calibration")]
    if calibrated:
        # The default scorer's calibrated false-alarm rate (the map's own null distribution) on the
        # queries: the share of static features (outside every box) and of boxes at each alpha.
        alphas = [c["alpha"] for c in calibrated[0][1]["calibration"]]
        print()
        print("| set | " + " | ".join(f"static at {a:g} | boxes at {a:g}" for a in alphas) + " |")
        print("|---|" + "---|---|" * len(alphas))
        for name, ev in calibrated:
            cells = " | ".join(f"{fmt(c['static_rate'], 4)} | {fmt(c['box_recall'])}" for c in ev["calibration"])
            print(f"| {name} | {cells} |")
    # Localization and time per query of the same runs (ms: means over the tasks).
    print()
    print("| set | tasks | top-1 | probe points per query | ms localize / extract / paper score |")
    print("|---|---|---|---|---|")
    for name, ev in rows:
        ms = ev.get("ms_per_query", {})
        print(f"| {name} | {ev['tasks']} | {fmt(ev['localization']['top1'], 2)} | "
              f"{fmt(ev.get('probe_points_per_query'), 0)} | {fmt(ms.get('localize'), 0)} / "
              f"{fmt(ms.get('extract'), 0)} / {fmt(ms.get('score'), 1)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/changedet_quality"))
