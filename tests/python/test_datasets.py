"""The dataset makers of scripts/datasets (docs/datasets.md): the folders they write follow
INTERFACES.md ("Sequence folder", "tasks.json"), the boxes are right, one seed gives one dataset."""
import collections
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2", reason="python3-opencv is needed by scripts/datasets (scripts/install-deps.sh)")

ROOT = pathlib.Path(__file__).resolve().parents[2]
MAKERS = ROOT / "scripts" / "datasets"
PHOTOS = pathlib.Path("/usr/share/doc/opencv-doc/examples/data")


def make(script, *args):
    r = subprocess.run([sys.executable, str(MAKERS / script), *map(str, args)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def read_tasks(folder):
    d = json.loads((folder / "tasks.json").read_text())
    assert set(d) == {"exclusion", "tasks"}
    assert isinstance(d["exclusion"], int) and d["exclusion"] >= 0
    for t in d["tasks"]:
        assert set(t) == {"query", "query_frame", "changes"}
        assert isinstance(t["query_frame"], int)
        assert (folder / t["query"]).is_file(), t["query"]
    return d


def check_boxes(folder, d, n_map):
    """Every box inside its query image with positive area; returns the number of boxes."""
    n = 0
    for t in d["tasks"]:
        assert 0 <= t["query_frame"] < n_map
        img = cv2.imread(str(folder / t["query"]), cv2.IMREAD_UNCHANGED)
        h, w = img.shape[:2]
        for b in t["changes"]:
            assert len(b) == 4 and all(isinstance(v, int) for v in b), b
            x0, y0, x1, y1 = b
            assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h, (t["query"], b, w, h)
            n += 1
    return n


def map_images(folder):
    return sorted(p for p in (folder / "images").iterdir() if p.suffix in (".png", ".jpg"))


def components_8(binary):
    """Boxes [x0, y0, x1, y1] (exclusive) and pixel counts of the 8-connected components of a
    boolean image, by breadth-first flood fill (independent of OpenCV)."""
    seen = np.zeros(binary.shape, bool)
    h, w = binary.shape
    out = []
    for y, x in zip(*np.nonzero(binary)):
        if seen[y, x]:
            continue
        seen[y, x] = True
        queue = collections.deque([(y, x)])
        ys, xs = [], []
        while queue:
            cy, cx = queue.popleft()
            ys.append(cy)
            xs.append(cx)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    ny, nx = cy + dy, cx + dx
                    if 0 <= ny < h and 0 <= nx < w and binary[ny, nx] and not seen[ny, nx]:
                        seen[ny, nx] = True
                        queue.append((ny, nx))
        out.append(([min(xs), min(ys), max(xs) + 1, max(ys) + 1], len(xs)))
    return out


def test_sbi2015(shared_data, tmp_path):
    seq = shared_data / "sbi2015-mini" / "HighwayI"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found")
    a, b = tmp_path / "a", tmp_path / "b"
    summary = make("make_sbi2015.py", seq, a)
    make("make_sbi2015.py", seq, b)
    assert (a / "tasks.json").read_bytes() == (b / "tasks.json").read_bytes()
    frames = sorted((seq / "input").glob("in*.png"))
    m = len(frames) // 2
    assert [p.name for p in map_images(a)] == [f"{i:06d}.png" for i in range(m)]
    assert (a / "images" / "000000.png").read_bytes() == frames[0].read_bytes()
    d = read_tasks(a)
    assert d["exclusion"] == 0
    assert [t["query"] for t in d["tasks"]] == [f"query/{p.name}" for p in frames[m:]]
    assert all(t["query_frame"] == m - 1 for t in d["tasks"])  # every query comes after the map
    n = check_boxes(a, d, m)
    assert n > 0 and f"{n} boxes" in summary
    # one known frame, counted independently: components of value 255 with >= 16 pixels
    task = d["tasks"][3]
    gt = seq / "groundtruth" / task["query"].replace("query/in", "gt")
    mask = cv2.imread(str(gt), cv2.IMREAD_GRAYSCALE)
    assert (mask == 170).any()  # the unknown band exists and must not count
    comps = components_8(mask == 255)
    expected = sorted(box for box, area in comps if area >= 16)
    assert len(task["changes"]) == len(expected) > 0
    assert sorted(task["changes"]) == expected


def test_pasted_kitti(shared_data, tmp_path):
    src = shared_data / "kitti-vo-mini" / "KITTI_sequence_2"
    if not src.is_dir() or not (PHOTOS / "butterfly.jpg").exists():
        pytest.skip("kitti-vo-mini or Debian's opencv-doc photos not found")
    args = ["--source", "kitti", "--sequence", 2, "--step", 3, "--shared", shared_data]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    make("make_pasted.py", "--out", a, "--seed", 7, *args)
    make("make_pasted.py", "--out", b, "--seed", 7, *args)
    make("make_pasted.py", "--out", c, "--seed", 8, *args)
    a, b, c = a / "kitti_seq2", b / "kitti_seq2", c / "kitti_seq2"
    assert (a / "tasks.json").read_bytes() == (b / "tasks.json").read_bytes()
    assert (a / "query" / "000003.png").read_bytes() == (b / "query" / "000003.png").read_bytes()
    assert (a / "tasks.json").read_bytes() != (c / "tasks.json").read_bytes()

    frames = sorted((src / "image_l").glob("*.png"))
    maps = map_images(a)
    assert len(maps) == len(frames) == 51
    assert len((a / "poses.txt").read_text().split()) == 51 * 12
    fx, fy, cx, cy = (float(v) for v in (a / "calib.txt").read_text().split())
    assert abs(fx - 718.856) < 1e-3 and fx == fy and 0 < cx < 1241 and 0 < cy < 376
    d = read_tasks(a)
    assert d["exclusion"] == 1
    assert [t["query_frame"] for t in d["tasks"]] == list(range(0, 51, 3))
    n = check_boxes(a, d, len(maps))
    assert n > 0
    # the pasted objects are inside their boxes: the query equals its map frame outside the
    # boxes (beyond the feather of a few px) and differs inside each box
    for t in d["tasks"]:
        q = cv2.imread(str(a / t["query"]), cv2.IMREAD_UNCHANGED).astype(int)
        f = cv2.imread(str(maps[t["query_frame"]]), cv2.IMREAD_UNCHANGED).astype(int)
        assert q.shape == f.shape and q.ndim == 2
        outside = np.ones(q.shape, bool)
        for x0, y0, x1, y1 in t["changes"]:
            assert np.abs(q[y0:y1, x0:x1] - f[y0:y1, x0:x1]).mean() > 1.0
            outside[max(0, y0 - 4):y1 + 4, max(0, x0 - 4):x1 + 4] = False
            assert x1 - x0 >= 0.04 * q.shape[1] - 2 and x1 - x0 <= 0.18 * q.shape[1] + 2
        assert (q[outside] == f[outside]).all(), t["query"]


def test_pasted_gardenspoint(shared_data, tmp_path):
    src = shared_data / "gardenspoint-mini"
    if not src.is_dir() or not (PHOTOS / "butterfly.jpg").exists():
        pytest.skip("gardenspoint-mini or Debian's opencv-doc photos not found")
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        make("make_pasted.py", "--out", out, "--source", "gardenspoint", "--seed", 1, "--shared", shared_data)
    assert (a / "tasks.json").read_bytes() == (b / "tasks.json").read_bytes()
    maps = map_images(a)
    assert len(maps) == 10
    assert len({cv2.imread(str(p)).shape for p in maps}) == 1  # one map size
    assert maps[4].read_bytes() == (src / "ref" / "4.jpg").read_bytes()
    d = read_tasks(a)
    assert d["exclusion"] == 0
    assert [t["query_frame"] for t in d["tasks"]] == list(range(10))
    assert check_boxes(a, d, 10) > 0
    day = cv2.imread(str(src / "query" / "0.jpg"))
    assert cv2.imread(str(a / d["tasks"][0]["query"])).shape == day.shape  # queries keep their size
    # --query-size map: the day images resized to the map's size first (`changedet evaluate` needs it)
    c = tmp_path / "c"
    make("make_pasted.py", "--out", c, "--source", "gardenspoint", "--query-size", "map", "--shared", shared_data)
    dc = read_tasks(c)
    assert check_boxes(c, dc, 10) > 0
    assert {cv2.imread(str(c / t["query"])).shape for t in dc["tasks"]} == {cv2.imread(str(maps[0])).shape}


def find_cli():
    exe = os.environ.get("CHANGEDET_BIN") or str(ROOT / "build" / "changedet")
    return exe if os.path.exists(exe) else None


def test_evaluate_runs_on_a_pasted_kitti_set(shared_data, tmp_path):
    """`changedet evaluate --dataset` reads a made folder (3 tasks of an 11-query KITTI set: about
    10 s)."""
    exe = find_cli()
    if exe is None:
        pytest.skip("changedet not built (CHANGEDET_BIN unset and no build/changedet)")
    if not (shared_data / "kitti-vo-mini" / "KITTI_sequence_1").is_dir() or not (PHOTOS / "butterfly.jpg").exists():
        pytest.skip("kitti-vo-mini or Debian's opencv-doc photos not found")
    make("make_pasted.py", "--out", tmp_path, "--source", "kitti", "--sequence", 1, "--step", 5,
         "--shared", shared_data)
    r = subprocess.run([exe, "evaluate", "--dataset", str(tmp_path / "kitti_seq1"), "--max-tasks", "3",
                        "--json", "-"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert j["tasks"] == 3 and j["boxes"] > 0
