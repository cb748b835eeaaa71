"""Draws README's notebook picture (docs/images/notebook_quickstart_overlay.png) from a run of
quickstart.ipynb: the overlay of its first task with change regions by changedet.plot.overlay, ground truth in green,
the best five change regions in magenta.

    (run quickstart.ipynb with CHANGEDET_NOTEBOOK_OUT=/tmp/qs, in Jupyter or through nbclient)
    PYTHONPATH=build/python /usr/bin/python3 examples/notebooks/make_readme_image.py /tmp/qs
"""
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import changedet as cd  # noqa: E402
import changedet.plot as cplot  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]


def main():
    out = pathlib.Path(sys.argv[1])  # the quickstart's CHANGEDET_NOTEBOOK_OUT
    data = out / "street"
    det = cd.ChangeDetector.load(str(out / "street.map"))
    tasks = json.loads((data / "tasks.json").read_text())
    seq = cd.Sequence.open(str(data))
    for i, task in enumerate(tasks["tasks"]):  # as the quickstart: the first query with change regions
        q = cd.DetectOptions()
        q.exclude_frame, q.exclusion = task["query_frame"], tasks["exclusion"]
        result = det.detect(seq.load_image(task["query_frame"]), q)
        if len(result.regions):
            break
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    cplot.overlay(result, ax=ax, gt_boxes=task["changes"])
    ax.set_title(f"quickstart: task {i}, {len(result)} features by likelihood of change\n"
                 "(green: ground truth, magenta: best change regions)", fontsize=9)
    fig.tight_layout()
    target = ROOT / "docs" / "images" / "notebook_quickstart_overlay.png"
    fig.savefig(target, dpi=80)
    print(f"wrote {target} ({target.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
