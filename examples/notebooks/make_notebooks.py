"""Writes the tutorial notebooks of this folder (quickstart.ipynb, kitti.ipynb) without outputs.

The notebooks are generated so that their code stays reviewable as plain Python here; edit
this file, then run

    /usr/bin/python3 examples/notebooks/make_notebooks.py

tests/python/test_notebooks.py executes both (nbclient) and fails on any cell error.
"""
import pathlib
import sys

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = pathlib.Path(__file__).resolve().parent

SETUP = '''\
import os, pathlib, sys, tempfile
try:
    import changedet as cd
except ImportError:  # not installed: use the build tree next to this checkout
    sys.path.insert(0, str(pathlib.Path("../../build/python").resolve()))
    import changedet as cd
import changedet.plot as cplot
from changedet.progress import tqdm_callback
import matplotlib.pyplot as plt
print("changedet", cd.__version__)'''

QUICKSTART = [
    new_markdown_cell("""\
# changedet quickstart

A robot drives a route and keeps a **view-sequence map**: the images it saw. Later it sees one
new image, with no GPS. changedet finds where in the map it is and scores every local feature
of the new image for **how likely it is a change** (a car that moved, a pedestrian, a new sign).

This notebook does the whole pipeline on a small simulated street (320×240, 1.35 laps of
a loop, so places come back): simulate → build a map → detect changes in one query → evaluate
the paper's protocol on all queries → plot Fig. G. It runs in well under a minute."""),
    new_code_cell(SETUP + '''
OUT = pathlib.Path(os.environ.get("CHANGEDET_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="changedet-quickstart-"))
OUT.mkdir(parents=True, exist_ok=True)
print("working folder:", OUT)'''),
    new_markdown_cell("""\
## 1. A ground-truthed route

The simulator renders a street scene along a loop and writes a dataset folder: `images/`,
`poses.txt`, `calib.txt`, `objects.json` and `tasks.json` (queries with their ground-truth change
boxes). `progress=` takes any callable; `tqdm_callback()` draws a bar."""),
    new_code_cell('''\
o = cd.sim.Options()
o.width, o.height = 320, 240
o.fx = o.fy = 795.0 * o.width / 1024
o.fps = 5                      # 1.8 m between frames
o.exclusion = 60               # a query's own +-60 frames are left out of its map
o.task_step = 10
o.seed = 11
o.image_format = "jpg"
o.frames = int(1.35 * cd.sim.Simulator(o).route_length / (o.speed / o.fps))
data = OUT / "street"
with tqdm_callback() as bar:
    sim_stats = cd.sim.simulate(str(data), options=o, progress=bar)
seq = cd.Sequence.open(str(data))
seq'''),
    new_markdown_cell("""\
## 2. The map

`build_map` runs ego-motion (KLT tracks, five-point odometry, anomaly ego-motion flags,
keyframes), learns the motion prior, trains the BoLCF vocabulary and index, and extracts the
SBoW features of the keyframes. Small vocabularies keep this quick. Ctrl-C (the stop button)
interrupts it within a frame. The detector shows itself as a summary card."""),
    new_code_cell('''\
opt = cd.ChangeDetectorOptions()
opt.motion_prior.database_size = 2000
opt.motion_prior.rounds = 10
opt.motion_prior.words = 200
opt.bolcf.vocabulary.words = 2048
det = cd.ChangeDetector(opt)
with tqdm_callback() as bar:
    build_stats = det.build_map(seq, progress=bar)
print(build_stats)
det.save(str(OUT / "street.map"))
det'''),
    new_markdown_cell("""\
## 3. Changes in one query

The first task whose query has change regions (the verified scorer finds none in some
queries: no feature scores above `RegionOptions.min_score`), localized with its own
neighbourhood left out (the loop-closure protocol). A `DetectionResult` displays as the overlay: the likelihood of change as a heatmap
on the query, its ten most likely features circled and its best change regions as magenta
boxes numbered by rank (`result.regions`, best first; `result.boxes` gives them as an N×4
array)."""),
    new_code_cell('''\
import json
tasks = json.loads((data / "tasks.json").read_text())
for task in tasks["tasks"]:
    query = seq.load_image(task["query_frame"])
    q = cd.DetectOptions()
    q.exclude_frame, q.exclusion = task["query_frame"], tasks["exclusion"]
    result = det.detect(query, q)
    if len(result.regions):
        break
print("query frame", task["query_frame"], result)
result'''),
    new_markdown_cell("One row per feature, as a pandas DataFrame (the most likely changes first):"),
    new_code_cell('''\
df = result.to_dataframe()
df.sort_values("likelihood", ascending=False).head(8)'''),
    new_markdown_cell("The change regions, one row each (box in query pixels, score, member features):"),
    new_code_cell('''\
print(result.boxes[:3])
result.regions_dataframe().head()'''),
    new_markdown_cell("""\
`changedet.plot` draws the same with matplotlib and returns the Axes for further styling: the
features with the best five regions (left), every region with its score (right); the
ground-truth change boxes of the task are in green."""),
    new_code_cell('''\
fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
cplot.overlay(result, ax=ax[0], gt_boxes=task["changes"])
cplot.regions(result, ax=ax[1], gt_boxes=task["changes"])
fig.tight_layout()
fig.savefig(OUT / "quickstart_overlay.png", dpi=72)'''),
    new_markdown_cell("""\
## 4. The paper's protocol on every task

`evaluate` localizes every query with its exclusion, scores it with the detector's scorer
(`verified` by default) and with the paper's scorer with and without the motion prior
(`iair_paper`, `iair_without_motion_prior`), and ranks all features of all tasks together
(IAIR: the inverse average inverse rank of the change boxes, smaller is better; `iair_ideal`
is the best possible). `scorers` compares other scorers on the same queries; the sweeps give
the data of Fig. G (the paper scorer's)."""),
    new_code_cell('''\
eo = cd.EvaluationOptions()
eo.sweep_r = [1, 2, 5, 10]
eo.sweep_bits = [32, 64, 128]
eo.sweep_keyframe_step = [5, 10, 20]
eo.scorers = ["paper", "flow_difference"]
with tqdm_callback() as bar:
    report = cd.evaluate(det, str(data), options=eo, progress=bar)
print(report)
report'''),
    new_code_cell('''\
report.to_dataframe().head()'''),
    new_markdown_cell("The scorers side by side (QUALITY.md's measures; AP and F1 of the regions at IoU 0.3 / 0.5):"),
    new_code_cell('''\
report.scorers_dataframe()'''),
    new_code_cell('''\
fig = cplot.fig_g(report)'''),
    new_markdown_cell("""\
## 5. Where the query is, along the map

The NBNN distance of the retrieved map frames; the grey ticks are the keyframes."""),
    new_code_cell('''\
ax = cplot.localization(result, det)
ax.axvspan(task["query_frame"] - tasks["exclusion"], task["query_frame"] + tasks["exclusion"], color="red",
           alpha=0.1, label="left out")
ax.legend(fontsize=8)
loaded = cd.ChangeDetector.load(str(OUT / "street.map"))
loaded'''),
    new_markdown_cell("""\
## 6. The camera stream

A robot sees a stream, not one image. `cd.DetectionStream(det)` (or the generator
`det.stream(...)`) is the online detector: a filter over
the map position (the stream's own odometry moves it, each frame's NBNN distances weigh it)
that yields one `StreamFrame` per frame, with the posterior's top map frames, a confidence, a
"lost" flag and the change regions. Here the last 30 frames of the route, which revisit the
start of the loop, with their own neighbourhood left out of the map as before.
`cplot.stream` draws the posterior's top map frames per stream frame (coloured by weight), the
filter's best frame (orange) and each frame's own single-frame top-1 (grey crosses);
`cplot.posterior` the belief over the whole map after the last frame."""),
    new_code_cell('''\
n = len(seq)
so = cd.StreamOptions()
so.detect.exclude_frame, so.detect.exclusion = n - 15, tasks["exclusion"] + 15
stream = cd.DetectionStream(det, so)  # det.stream(images, so) is the same as a generator
frames = [stream.push(seq.load_image(i), float(i)) for i in range(n - 30, n)]
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 3.2))
cplot.stream(frames, det, ax=ax)
cplot.posterior(stream, det, ax=ax2)
fig.tight_layout()
last = frames[-1]
print(f"last frame: best map frame {last.best_frame}, confidence {last.confidence:.2f}, lost {last.lost}, "
      f"{len(last.regions)} change regions, {last.ms['total']:.0f} ms")'''),
]

KITTI = [
    new_markdown_cell("""\
# changedet on real images: KITTI

Two 51-frame excerpts of the KITTI odometry benchmark (left grayscale camera, ground-truth
poses) from `../shared/data/kitti-vo-mini`: sequence 1 drives nearly straight, sequence 2 takes
a 98° turn. We run the visual odometry, look at the **anomaly ego-motion** flags on the turn
(the frames whose tracks do not teach the motion prior), build a map and localize frames with
their neighbours left out.

The data is not part of the repository (KITTI's licence): without it the first cell says so
and stops."""),
    new_code_cell(SETUP + '''
import numpy as np

DATA = pathlib.Path(os.environ.get("CHANGEDET_SHARED_DATA_DIR") or "../../../shared/data") / "kitti-vo-mini"
if not (DATA / "KITTI_sequence_2").is_dir():
    class StopNotebook(Exception):
        def _render_traceback_(self):  # IPython: stop "Run all" without a traceback
            return []
    print(f"KITTI mini data not found at {DATA.resolve()}: set CHANGEDET_SHARED_DATA_DIR; skipping this notebook.")
    raise StopNotebook()
seq = cd.Sequence.open(str(DATA / "KITTI_sequence_2"))
seq'''),
    new_markdown_cell("""\
## 1. Visual odometry

KLT tracks between adjacent frames and a five-point relative pose; the scale comes from the
ground-truth poses. The chained path against the ground truth (bird's-eye view):"""),
    new_code_cell('''\
vo = cd.VisualOdometry(seq.intrinsics())
frames = vo.run(seq)
gt = [seq.frame(i).pose for i in range(len(seq))]
path = cd.chain_poses(frames, gt[0])
est = np.array([p.t for p in path])
ref = np.array([p.t for p in gt])
fig, ax = plt.subplots(figsize=(4.5, 4.5))
ax.plot(ref[:, 0], ref[:, 2], "k-", label="ground truth")
ax.plot(est[:, 0], est[:, 2], "o-", ms=3, label="visual odometry")
ax.set_xlabel("x (m)"); ax.set_ylabel("z (m)"); ax.set_aspect("equal"); ax.legend()
print(f"end point error {np.linalg.norm(est[-1] - ref[-1]):.2f} m over {seq.path_length():.1f} m")'''),
    new_markdown_cell("""\
## 2. Anomaly ego-motion on the turn

The curvature of the camera path per frame; frames whose curvature is anomalous are flagged
(red) and left out of the motion prior's training. Keyframes are every 5th frame (the default
keyframe step)."""),
    new_code_cell('''\
curv = [f.curvature_deg for f in frames]
flag = [f.index for f in frames if f.anomaly]
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot(curv, "-", color="gray")
ax.scatter(flag, [curv[i] for i in flag], color="tab:red", zorder=3, label=f"anomaly ({len(flag)} frames)")
for k in (f.index for f in frames if f.keyframe):
    ax.axvline(k, color="tab:blue", lw=0.6, alpha=0.5)
ax.set_xlabel("frame"); ax.set_ylabel("curvature (deg)"); ax.legend()
print("anomaly frames:", flag)
print("keyframes:", [f.index for f in frames if f.keyframe])'''),
    new_code_cell('''\
straight = cd.Sequence.open(str(DATA / "KITTI_sequence_1"))
flags1 = [f.anomaly for f in cd.VisualOdometry(straight.intrinsics()).run(straight)]
print(f"sequence 1 (straight): {sum(flags1)} of {len(flags1)} frames flagged")'''),
    new_markdown_cell("""\
## 3. A map of sequence 2, and localization

The map's BoLCF vocabulary is trained on its own frames here (small, for speed). Each 5th
frame is localized with itself and its two neighbours on each side left out, so the best
answer is 3 frames (about 3 m) away."""),
    new_code_cell('''\
opt = cd.ChangeDetectorOptions()
opt.bolcf.vocabulary.words = 512
opt.motion_prior.database_size = 1000
opt.motion_prior.rounds = 5
opt.motion_prior.words = 100
det = cd.ChangeDetector(opt)
with tqdm_callback() as bar:
    print(det.build_map(seq, progress=bar))
det'''),
    new_code_cell('''\
import pandas as pd
rows = []
for i in range(0, len(seq), 5):
    q = cd.DetectOptions()
    q.exclude_frame, q.exclusion = i, 2
    best = det.localize(seq.load_image(i), 3, q)[0]
    rows.append({"query": i, "best": best.frame, "distance": best.distance,
                 "error_m": float(np.linalg.norm(gt[best.frame].t - gt[i].t))})
loc = pd.DataFrame(rows)
print(f"median localization error {loc.error_m.median():.2f} m")
loc'''),
    new_markdown_cell("""\
## 4. Likelihood of change on a real frame

Frame 25 against its neighbours (the map has no changes to find here: the likelihoods show
what the scorer makes of parallax and of the tracks near the turn)."""),
    new_code_cell('''\
q = cd.DetectOptions()
q.exclude_frame, q.exclusion = 25, 2
result = det.detect(seq.load_image(25), q)
result'''),
]


def notebook(cells):
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def main():
    for name, cells in (("quickstart.ipynb", QUICKSTART), ("kitti.ipynb", KITTI)):
        nb = notebook(cells)
        nbformat.validate(nb)
        path = HERE / name
        # Stable cell ids, so that regenerating an unchanged notebook gives the same file.
        for i, c in enumerate(nb.cells):
            c["id"] = f"{path.stem}-{i:02d}"
        nbformat.write(nb, str(path))
        print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
