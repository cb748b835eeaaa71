"""changedet from Python, the way a notebook runs it.

Simulates a small loop route, builds a view-sequence map, detects changes in one query,
plots IAIR against R and against the code length B, the motion prior's effect against the
keyframe step (the paper's Fig. G), and shows the query with its features coloured by
likelihood.

    PYTHONPATH=build/python /usr/bin/python3 examples/python/notebook_demo.py --out /tmp/nb [--show]

Without --show the figures are only written as PNG (as in CI).
"""
import argparse
import json
import math
import pathlib

import matplotlib
import numpy as np

import changedet as cd


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="folder for the dataset, the map and the figures")
    ap.add_argument("--size", default="320x240", help="image size WxH")
    ap.add_argument("--laps", type=float, default=1.35, help="laps of the loop to drive")
    ap.add_argument("--show", action="store_true", help="open the figures in windows")
    args = ap.parse_args()
    if not args.show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = (int(v) for v in args.size.split("x"))

    # 1. A ground-truthed dataset: a loop driven more than once, so places come back.
    o = cd.sim.Options()
    o.width, o.height = w, h
    o.fx = o.fy = 795.0 * w / 1024
    o.fps = 5
    o.exclusion = 60
    o.task_step = 10
    o.image_format = "jpg"
    o.frames = int(math.ceil(args.laps * cd.sim.Simulator(o).route_length / (o.speed / o.fps)))
    data = out / "dataset"
    stats = cd.sim.simulate(str(data), options=o)
    print(f"simulated {stats.frames} frames, {stats.tasks} tasks, {stats.change_boxes} change boxes")

    # 2. The map.
    opt = cd.ChangeDetectorOptions()
    opt.bolcf.vocabulary.words = 4096
    det = cd.ChangeDetector(opt)
    bs = det.build_map(cd.Sequence.open(str(data)))
    print(f"map: {bs.frames} frames, {bs.keyframes} keyframes, {bs.motion_words} motion words, "
          f"{bs.vocabulary_words} BoLCF words in {bs.ms['total'] / 1000:.1f} s")
    det.save(str(out / "route.map"))

    # 3. One query of the loop-closure protocol: its own neighbourhood is left out.
    tasks = json.loads((data / "tasks.json").read_text())
    task = tasks["tasks"][0]
    img = cd.Sequence.open(str(data)).load_image(task["query_frame"])
    q = cd.DetectOptions()
    q.exclude_frame, q.exclusion = task["query_frame"], tasks["exclusion"]
    r = det.detect(img, q)
    print(f"query {task['query']}: {len(r)} features, references {r.references}, "
          + ", ".join(f"{k} {v:.0f} ms" for k, v in r.ms.items()))

    # 4. The protocol over all tasks, with the sweeps of the paper's Fig. G: IAIR against R
    #    and against B, and the motion prior's effect against the keyframe step (same tasks,
    #    same localization; features the map does not store are extracted from the images).
    eo = cd.EvaluationOptions()
    eo.sweep_r = [1, 2, 3, 5, 10]
    eo.sweep_bits = [32, 64, 128, 256]
    eo.sweep_keyframe_step = [1, 5, 10, 20]
    rep = cd.evaluate(det, str(data), options=eo)
    print(f"IAIR {rep['iair']:.2f} (without prior {rep['iair_without_motion_prior']:.2f}), "
          f"top-10 localization {rep['localization']['top10']:.2f}")
    for row in rep["prior_effect_vs_keyframe_step"]:
        print(f"keyframe step {row['step']}: prior better in {row['better']}, worse in {row['worse']}, "
              f"equal in {row['equal']} tasks")

    fig, ax = plt.subplots(2, 2, figsize=(10, 7.2))
    ax = ax.ravel()
    ax[0].plot([p["R"] for p in rep["iair_vs_r"]], [p["iair"] for p in rep["iair_vs_r"]], "o-")
    ax[0].set_xlabel("R")
    ax[0].set_ylabel("IAIR (smaller is better)")
    ax[0].set_title("IAIR vs R")
    bits = [p["B"] for p in rep["iair_vs_bits"]]
    ax[1].plot(bits, [p["iair"] for p in rep["iair_vs_bits"]], "o-", label="with motion prior")
    ax[1].plot(bits, [p["iair_without_motion_prior"] for p in rep["iair_vs_bits"]], "s--", label="without")
    ax[1].set_xscale("log", base=2)
    ax[1].set_xticks(bits, [str(b) for b in bits])
    ax[1].set_xlabel("B (bits per code)")
    ax[1].set_ylabel("IAIR")
    ax[1].set_title("IAIR vs B")
    ax[1].legend()
    steps = [p["step"] for p in rep["prior_effect_vs_keyframe_step"]]
    pos = np.arange(len(steps))
    counts = {k: [p[k] for p in rep["prior_effect_vs_keyframe_step"]] for k in ("better", "equal", "worse")}
    bottom = np.zeros(len(steps))
    for k, colour in (("better", "tab:green"), ("equal", "tab:gray"), ("worse", "tab:red")):
        ax[2].bar(pos, counts[k], bottom=bottom, color=colour, label=f"prior {k}")
        bottom += counts[k]
    ax[2].set_xticks(pos, [str(s) for s in steps])
    ax[2].set_xlabel("keyframe step (frames)")
    ax[2].set_ylabel("tasks")
    ax[2].set_title("motion prior effect vs keyframe step")
    ax[2].legend(fontsize=8)
    ax[3].imshow(img[:, :, ::-1])
    order = np.argsort(r.likelihood)
    sc = ax[3].scatter(r.xy[order, 0], r.xy[order, 1], c=r.likelihood[order], s=10, cmap="inferno")
    for x0, y0, x1, y1 in task["changes"]:
        ax[3].add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="lime", lw=1.5))
    ax[3].set_title("likelihood of change (green: ground truth)")
    ax[3].axis("off")
    fig.colorbar(sc, ax=ax[3], fraction=0.035)
    fig.tight_layout()
    fig.savefig(out / "notebook_demo.png", dpi=110)
    print(f"wrote {out / 'notebook_demo.png'}")
    if args.show:
        plt.show()


if __name__ == "__main__":
    main()
