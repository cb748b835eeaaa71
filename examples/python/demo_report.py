"""Turns the demo's outputs into a plot (IAIR vs R) and a short Markdown report.

usage: demo_report.py DEMO_DIR SECONDS
"""
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(out: pathlib.Path, seconds: int) -> None:
    ev = json.loads((out / "evaluate.json").read_text())
    info = json.loads((out / "map_info.json").read_text())
    det = json.loads((out / "detect.json").read_text())

    rs = [row["R"] for row in ev["iair_vs_r"]]
    iairs = [row["iair"] for row in ev["iair_vs_r"]]
    fig, ax = plt.subplots(figsize=(4.5, 3.2), dpi=120)
    ax.plot(rs, iairs, "o-", label="paper's L, with motion prior")
    ax.axhline(ev["iair_without_motion_prior"], color="gray", ls="--",
               label=f"paper's L without prior (R={ev['parameters']['R']})")
    ax.axhline(ev["iair"], color="tab:green", ls="-",
               label=f"{ev.get('scorer', 'default')} scorer (R={ev['parameters']['R']})")
    ax.axhline(ev["iair_ideal"], color="black", ls=":", label="ideal (n / H_n)")
    ax.set_xlabel("R (reference images)")
    ax.set_ylabel("IAIR (smaller is better)")
    ax.set_title("Change detection vs R")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "iair_vs_r.png")

    loc = ev["localization"]
    lines = [
        "# changedet demo report",
        "",
        f"Map: {info['frames']} frames, {info['keyframes']} keyframes, {info['motion_words']} motion words, "
        f"{info['vocabulary_words']} BoLCF words, {info['bytes'] / 1e6:.1f} MB"
        + (f" (the vocabulary file it references: {info['vocabulary_bytes'] / 1e6:.1f} MB more)."
           if info.get("vocabulary_bytes") else "."),
        "",
        f"Tasks: {ev['tasks']} queries with {ev['boxes']} change boxes.",
        "",
        "| measure | value |",
        "|---|---|",
        f"| IAIR, {ev.get('scorer', 'default')} scorer | {ev['iair']:.2f} ({ev['iair'] / ev['iair_ideal']:.2f}x the ideal "
        f"{ev['iair_ideal']:.2f}) |",
        f"| feature AUC / region AP at IoU 0.3, 0.5 | {ev['auc']:.3f} / {ev['ap30']:.3f}, {ev['ap50']:.3f} |",
        f"| IAIR, paper's L with motion prior | {ev['iair_paper']:.2f} |",
        f"| IAIR, paper's L without motion prior | {ev['iair_without_motion_prior']:.2f} |",
        f"| tasks where the prior helps | {ev['motion_prior_better_share']:.2f} |",
        f"| localization top-1 / 2 / 5 / 10 | {loc['top1']:.2f} / {loc['top2']:.2f} / {loc['top5']:.2f} / {loc['top10']:.2f} |",
        f"| median top-1 localization error | {loc['median_top1_error_m']:.1f} m |",
    ]
    for stage, ms in ev["ms_per_query"].items():
        lines.append(f"| ms per query, {stage} | {ms:.1f} |")
    lines += [
        "",
        f"Overlay (`overlay.png`): {len(det['features'])} points of task 0's query, references {det['references']}, "
        f"{len(det.get('regions', []))} change regions (magenta, numbered by rank).",
        "",
        f"Whole demo: {seconds} s.",
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]), int(sys.argv[2]))
