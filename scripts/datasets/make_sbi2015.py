#!/usr/bin/python3
"""Turns one SBI2015 sequence (../shared/data/sbi2015-mini/<seq>) into a changedet dataset
folder for `changedet evaluate --dataset OUT_DIR` (INTERFACES.md, "Sequence folder").

    /usr/bin/python3 scripts/datasets/make_sbi2015.py SEQ_DIR OUT_DIR [--force]

SEQ_DIR holds input/inNNNNNN.png and groundtruth/gtNNNNNN.png (NNNNNN = the original frame
number). Frames are sorted by number; with n frames the first n // 2 are the map
(OUT_DIR/images/000000.png ..., the files copied byte for byte) and the rest are the queries
(OUT_DIR/query/inNNNNNN.png, copied as well). Each query is one task whose change boxes are the
8-connected components of mask value 255 with at least 16 pixels (pixel count, not box area),
written as [x0, y0, x1, y1] with x1 = max x + 1 and y1 = max y + 1 (exclusive). Mask value 170
(unknown / boundary band) and 0 are not change. A query with no such component is still a task.
"exclusion" is 0 (nothing is left out of the map) and "query_frame" is the map frame nearest in
time by original frame number, which for a query taken after the whole map is the last map
frame (index n // 2 - 1). No poses.txt or calib.txt is written (static camera, no calibration).
docs/datasets.md describes the output.
"""
import argparse
import json
import pathlib
import re
import shutil
import sys

import cv2
import numpy as np

MIN_AREA = 16          # pixels of a component
CHANGE_VALUE = 255     # mask value of a moving object


def change_boxes(mask, min_area=MIN_AREA):
    """[x0, y0, x1, y1] (x1, y1 exclusive) of every 8-connected component of mask == 255 with at
    least min_area pixels, sorted by (y0, x0)."""
    binary = (mask == CHANGE_VALUE).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    boxes = []
    for i in range(1, n):  # label 0 is the background
        x, y, w, h, area = (int(v) for v in stats[i])
        if area >= min_area:
            boxes.append([x, y, x + w, y + h])
    boxes.sort(key=lambda b: (b[1], b[0], b[3], b[2]))
    return boxes


def write_tasks(path, exclusion, tasks):
    """tasks.json (INTERFACES.md) with one task a line."""
    lines = [json.dumps(t, separators=(", ", ": ")) for t in tasks]
    with open(path, "w") as f:
        f.write('{"exclusion": %d,\n "tasks": [\n  ' % exclusion + ",\n  ".join(lines) + "\n]}\n")


def numbered(folder, prefix):
    """{frame number: path} of folder/<prefix>NNNNNN.png."""
    out = {}
    pat = re.compile(re.escape(prefix) + r"(\d+)\.png$")
    for p in folder.iterdir():
        m = pat.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def make(seq_dir, out_dir, force=False):
    seq_dir, out_dir = pathlib.Path(seq_dir), pathlib.Path(out_dir)
    inputs = numbered(seq_dir / "input", "in")
    masks = numbered(seq_dir / "groundtruth", "gt")
    if len(inputs) < 2:
        raise SystemExit(f"make_sbi2015: {seq_dir}/input: need at least 2 frames inNNNNNN.png, found {len(inputs)}")
    numbers = sorted(inputs)
    missing = [n for n in numbers if n not in masks]
    if missing:
        raise SystemExit(f"make_sbi2015: {seq_dir}/groundtruth: no mask for frame(s) {missing[:5]}")
    m = len(numbers) // 2
    map_numbers, query_numbers = numbers[:m], numbers[m:]

    if out_dir.exists() and any(out_dir.iterdir()):
        if not force:
            raise SystemExit(f"make_sbi2015: {out_dir} exists and is not empty "
                             "(--force replaces its images/, query/ and tasks.json)")
        for d in ("images", "query"):
            shutil.rmtree(out_dir / d, ignore_errors=True)
        (out_dir / "tasks.json").unlink(missing_ok=True)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    (out_dir / "query").mkdir(parents=True, exist_ok=True)
    size = None
    for i, n in enumerate(map_numbers):
        img = cv2.imread(str(inputs[n]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SystemExit(f"make_sbi2015: cannot read {inputs[n]}")
        if size is None:
            size = img.shape[:2]
        elif img.shape[:2] != size:
            raise SystemExit(f"make_sbi2015: {inputs[n]}: size {img.shape[1]}x{img.shape[0]}, "
                             f"the first map frame is {size[1]}x{size[0]}")
        shutil.copyfile(inputs[n], out_dir / "images" / f"{i:06d}.png")

    tasks, n_boxes = [], 0
    map_arr = np.array(map_numbers)
    for n in query_numbers:
        mask = cv2.imread(str(masks[n]), cv2.IMREAD_GRAYSCALE)
        img = cv2.imread(str(inputs[n]), cv2.IMREAD_UNCHANGED)
        if mask is None or img is None:
            raise SystemExit(f"make_sbi2015: cannot read frame {n} of {seq_dir}")
        if mask.shape[:2] != img.shape[:2]:
            raise SystemExit(f"make_sbi2015: {masks[n]}: mask size differs from its frame")
        name = inputs[n].name
        shutil.copyfile(inputs[n], out_dir / "query" / name)
        boxes = change_boxes(mask)
        n_boxes += len(boxes)
        nearest = int(np.argmin(np.abs(map_arr - n)))  # first of equally near frames
        tasks.append({"query": f"query/{name}",
                      "query_frame": min(nearest, m - 1),
                      "changes": boxes})
    write_tasks(out_dir / "tasks.json", 0, tasks)
    with_boxes = sum(1 for t in tasks if t["changes"])
    print(f"{seq_dir.name}: {m} map frames ({size[1]}x{size[0]}), {len(tasks)} tasks "
          f"({with_boxes} with changes), {n_boxes} boxes -> {out_dir}")
    return tasks


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seq_dir", help="an SBI2015 sequence: input/inNNNNNN.png, groundtruth/gtNNNNNN.png")
    ap.add_argument("out_dir", help="dataset folder to write (images/, query/, tasks.json)")
    ap.add_argument("--force", action="store_true", help="replace a previous output in out_dir")
    a = ap.parse_args(argv)
    make(a.seq_dir, a.out_dir, a.force)
    return 0


if __name__ == "__main__":
    sys.exit(main())
