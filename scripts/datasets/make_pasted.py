#!/usr/bin/python3
"""A semi-real changedet dataset: crops of real photos pasted into real frames at known boxes,
for `changedet evaluate --dataset DIR` (INTERFACES.md, "Sequence folder" and "tasks.json").

    /usr/bin/python3 scripts/datasets/make_pasted.py --out OUT_DIR --source kitti [--sequence 1|2]
        [--step N] [--seed S] [--shared ../shared/data] [--force]
    /usr/bin/python3 scripts/datasets/make_pasted.py --out OUT_DIR --source gardenspoint
        [--query-size own|map] [--seed S] [--shared ../shared/data] [--force]

--source kitti writes OUT_DIR/kitti_seq1 and OUT_DIR/kitti_seq2 (only one with --sequence) from
kitti-vo-mini/KITTI_sequence_N: the map is the sequence's 51 frames (images/, poses.txt as it is,
calib.txt "fx fy cx cy" from P0), the queries are every --step-th frame (default every frame)
with objects pasted in, "exclusion": 1 (a query's own frame and its two neighbours are left out
of its map) and "query_frame" = the frame index.
--source gardenspoint writes OUT_DIR itself from gardenspoint-mini: the map is the 10 night
images ref/0..9.jpg (images/000000.jpg ..., copied as they are), the queries are the 10 day
images query/0..9.jpg with objects pasted in (query/000000.png ..., at their own size 960x540,
or with --query-size map resized to the map's 640x360 first; evaluate takes either),
"exclusion": 0 and "query_frame" = the index of the night pair.

Objects are crops of the photos OpenCV ships in Debian's opencv-doc
(/usr/share/doc/opencv-doc/examples/data, PHOTOS below): a random crop, resized to a width of
4-18 % of the frame width with an aspect (w/h) in [0.5, 2], shaped by a rectangle, ellipse or
blob alpha mask feathered by a Gaussian of sigma 0.6-1.0 px, pasted at a random place that
keeps it inside the frame and apart from the other objects of the query. Every query gets 1-3
objects, except about 15 % that get none (tasks without change). A change box is the tight box
of the pasted alpha > 0.5, [x0, y0, x1, y1] with x1, y1 exclusive. Grey frames (KITTI) get grey
objects. Everything is drawn from numpy's default_rng([seed, source, sequence]), so one seed
gives the same files. OUT_DIR/pasted.json lists which photo and shape made each box.
docs/datasets.md describes the output.
"""
import argparse
import gzip
import json
import pathlib
import shutil
import sys

import cv2
import numpy as np

PHOTO_DIR = pathlib.Path("/usr/share/doc/opencv-doc/examples/data")
PHOTOS = ["butterfly.jpg", "apple.jpg", "orange.jpg", "baboon.jpg", "HappyFish.jpg", "messi5.jpg",
          "box.png", "LinuxLogo.jpg", "WindowsLogo.jpg", "fruits.jpg", "smarties.png", "squirrel_cls.jpg"]

WIDTH_RANGE = (0.04, 0.18)    # object width as a share of the frame width
ASPECT_RANGE = (0.5, 2.0)     # object width / height
MAX_HEIGHT = 0.8              # object height at most this share of the frame height
FEATHER_SIGMA = (0.6, 1.0)    # px: a 1-2 px alpha ramp
EMPTY_SHARE = 0.15            # queries without any object
OBJECTS = (1, 3)              # objects per query otherwise
PAD = 4                       # px around the hard mask, room for the feather
SOURCE_ID = {"kitti": 1, "gardenspoint": 2}


def default_shared():
    return pathlib.Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def load_photos(photo_dir=PHOTO_DIR):
    """[(name, BGR image)] of PHOTOS that exist (plain or .gz); at least 3 needed."""
    out = []
    for name in PHOTOS:
        p = photo_dir / name
        if p.exists():
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        elif p.with_name(name + ".gz").exists():
            data = np.frombuffer(gzip.decompress(p.with_name(name + ".gz").read_bytes()), np.uint8)
            img = cv2.imdecode(data, cv2.IMREAD_COLOR)
        else:
            continue
        if img is not None and min(img.shape[:2]) >= 32:
            out.append((name, img))
    if len(out) < 3:
        raise SystemExit(f"make_pasted: found {len(out)} of the object photos in {photo_dir} "
                         "(install Debian's opencv-doc: scripts/install-deps.sh)")
    return out


def shape_mask(rng, w, h):
    """(kind, hard 0/1 float mask of h x w)."""
    kind = ["rectangle", "ellipse", "blob"][int(rng.integers(3))]
    if kind == "rectangle":
        return kind, np.ones((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    u = (xx + 0.5 - w / 2) / (w / 2)
    v = (yy + 0.5 - h / 2) / (h / 2)
    r = np.hypot(u, v)
    if kind == "ellipse":
        m = r <= 1.0
    else:
        # a star-shaped blob: radius R(t) = 1 + sum of a few low harmonics of the angle t,
        # stretched so that its extent in x and y is exactly the box
        ks = np.array([2, 3, 4, 5])
        amp = rng.uniform(0.03, 0.12, size=4)
        phase = rng.uniform(0, 2 * np.pi, size=4)

        def radius(t):
            return 1.0 + (amp * np.cos(ks * t[..., None] + phase)).sum(axis=-1)

        t = np.linspace(-np.pi, np.pi, 1441)
        ex = float(np.max(radius(t) * np.abs(np.cos(t))))
        ey = float(np.max(radius(t) * np.abs(np.sin(t))))
        us, vs = u * ex, v * ey
        m = np.hypot(us, vs) <= radius(np.arctan2(vs, us))
    return kind, m.astype(np.float32)


def make_object(rng, photos, frame_w, frame_h, grey):
    """One object: (photo name, shape kind, canvas image float32, alpha float32)."""
    name, photo = photos[int(rng.integers(len(photos)))]
    w = frame_w * rng.uniform(*WIDTH_RANGE)
    aspect = float(np.exp(rng.uniform(np.log(ASPECT_RANGE[0]), np.log(ASPECT_RANGE[1]))))
    h = w / aspect
    if h > MAX_HEIGHT * frame_h:
        h = MAX_HEIGHT * frame_h
        w = h * aspect
    w, h = max(8, int(round(w))), max(8, int(round(h)))
    # a crop of the photo with the object's aspect, 35-100 % of the largest that fits
    ph, pw = photo.shape[:2]
    cw_max = min(pw, ph * w / h)
    cw = max(8.0, cw_max * rng.uniform(0.35, 1.0))
    ch = cw * h / w
    cw, ch = min(pw, int(round(cw))), min(ph, int(round(ch)))
    cx = int(rng.integers(0, pw - cw + 1))
    cy = int(rng.integers(0, ph - ch + 1))
    crop = photo[cy:cy + ch, cx:cx + cw]
    interp = cv2.INTER_AREA if cw > w else cv2.INTER_LINEAR
    obj = cv2.resize(crop, (w, h), interpolation=interp)
    if grey:
        obj = cv2.cvtColor(obj, cv2.COLOR_BGR2GRAY)
    kind, hard = shape_mask(rng, w, h)
    sigma = rng.uniform(*FEATHER_SIGMA)
    hard = cv2.copyMakeBorder(hard, PAD, PAD, PAD, PAD, cv2.BORDER_CONSTANT, value=0)
    alpha = cv2.GaussianBlur(hard, (0, 0), sigma)
    canvas = cv2.copyMakeBorder(obj, PAD, PAD, PAD, PAD, cv2.BORDER_REPLICATE).astype(np.float32)
    return name, kind, canvas, alpha


def paste_objects(rng, frame, photos):
    """frame with 0-3 objects pasted; returns (image, boxes, [{photo, shape, box}])."""
    fh, fw = frame.shape[:2]
    grey = frame.ndim == 2
    if rng.random() < EMPTY_SHARE:
        count = 0
    else:
        count = int(rng.integers(OBJECTS[0], OBJECTS[1] + 1))
    out = frame.astype(np.float32)
    boxes, info = [], []
    for _ in range(count):
        name, kind, canvas, alpha = make_object(rng, photos, fw, fh, grey)
        ch, cw = alpha.shape
        ys, xs = np.nonzero(alpha > 0.5)
        placed = False
        for _try in range(50):
            if cw > fw or ch > fh:
                break
            x = int(rng.integers(0, fw - cw + 1))
            y = int(rng.integers(0, fh - ch + 1))
            box = [x + int(xs.min()), y + int(ys.min()), x + int(xs.max()) + 1, y + int(ys.max()) + 1]
            # apart from the other objects by at least 2 px
            if all(box[0] >= b[2] + 2 or b[0] >= box[2] + 2 or box[1] >= b[3] + 2 or b[1] >= box[3] + 2
                   for b in boxes):
                placed = True
                break
        if not placed:
            continue
        region = out[y:y + ch, x:x + cw]
        a = alpha if grey else alpha[:, :, None]
        region[...] = a * canvas + (1.0 - a) * region
        boxes.append(box)
        info.append({"photo": name, "shape": kind, "box": box})
    return np.clip(np.rint(out), 0, 255).astype(np.uint8), boxes, info


def write_tasks(path, exclusion, tasks):
    """tasks.json (INTERFACES.md) with one task a line."""
    lines = [json.dumps(t, separators=(", ", ": ")) for t in tasks]
    with open(path, "w") as f:
        f.write('{"exclusion": %d,\n "tasks": [\n  ' % exclusion + ",\n  ".join(lines) + "\n]}\n")


def prepare_out(out_dir, force):
    out_dir = pathlib.Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not force:
            raise SystemExit(f"make_pasted: {out_dir} exists and is not empty (--force replaces its "
                             "images/, query/, tasks.json, pasted.json, poses.txt, calib.txt)")
        for d in ("images", "query"):
            shutil.rmtree(out_dir / d, ignore_errors=True)
        for f in ("tasks.json", "pasted.json", "poses.txt", "calib.txt"):
            (out_dir / f).unlink(missing_ok=True)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    (out_dir / "query").mkdir(parents=True, exist_ok=True)
    return out_dir


def read_numbers(path, per_line):
    rows = []
    for i, line in enumerate(pathlib.Path(path).read_text().splitlines(), 1):
        body = line.split(":", 1)[1] if ":" in line else line
        if not body.strip():
            continue
        v = [float(t) for t in body.split()]
        if len(v) != per_line:
            raise SystemExit(f"make_pasted: {path}:{i}: expected {per_line} numbers, got {len(v)}")
        rows.append(v)
    return rows


def finish(out_dir, exclusion, tasks, info, meta, size_note):
    write_tasks(out_dir / "tasks.json", exclusion, tasks)
    with open(out_dir / "pasted.json", "w") as f:
        json.dump(dict(meta, queries=info), f, indent=1)
        f.write("\n")
    n_boxes = sum(len(t["changes"]) for t in tasks)
    empty = sum(1 for t in tasks if not t["changes"])
    print(f"{out_dir.name}: {size_note}, {len(tasks)} tasks ({empty} without change), {n_boxes} boxes -> {out_dir}")


def make_kitti(shared, out_dir, sequence, seed, step, photos, force):
    src = shared / "kitti-vo-mini" / f"KITTI_sequence_{sequence}"
    frames = sorted((src / "image_l").glob("*.png"))
    if not frames:
        raise SystemExit(f"make_pasted: no frames in {src}/image_l")
    out_dir = prepare_out(out_dir, force)
    rng = np.random.default_rng([seed, SOURCE_ID["kitti"], sequence])
    size = None
    for i, p in enumerate(frames):
        shutil.copyfile(p, out_dir / "images" / f"{i:06d}.png")
    poses = read_numbers(src / "poses.txt", 12)
    if len(poses) != len(frames):
        raise SystemExit(f"make_pasted: {src}/poses.txt: {len(poses)} poses for {len(frames)} frames")
    # KITTI poses are camera-to-world [R|t], row-major: the INTERFACES.md convention already
    with open(out_dir / "poses.txt", "w") as f:
        for v in poses:
            f.write(" ".join(f"{x:.9e}" for x in v) + "\n")
    p0 = read_numbers(src / "calib.txt", 12)[0]
    with open(out_dir / "calib.txt", "w") as f:
        f.write(f"{p0[0]:.6f} {p0[5]:.6f} {p0[2]:.6f} {p0[6]:.6f}\n")
    tasks, info = [], []
    for i in range(0, len(frames), step):
        frame = cv2.imread(str(frames[i]), cv2.IMREAD_UNCHANGED)
        if frame is None:
            raise SystemExit(f"make_pasted: cannot read {frames[i]}")
        if size is None:
            size = frame.shape[:2]
        img, boxes, objs = paste_objects(rng, frame, photos)
        name = f"query/{i:06d}.png"
        cv2.imwrite(str(out_dir / name), img)
        tasks.append({"query": name, "query_frame": i, "changes": boxes})
        info.append({"query": name, "source_frame": frames[i].name, "objects": objs})
    meta = {"source": f"kitti-vo-mini/KITTI_sequence_{sequence}", "seed": seed, "step": step}
    finish(out_dir, 1, tasks, info, meta, f"{len(frames)} map frames {size[1]}x{size[0]} grey")


def make_gardenspoint(shared, out_dir, seed, photos, force, query_size="own"):
    src = shared / "gardenspoint-mini"
    refs = sorted((src / "ref").glob("*.jpg"), key=lambda p: int(p.stem))
    days = {int(p.stem): p for p in (src / "query").glob("*.jpg")}
    if not refs or any(int(p.stem) not in days for p in refs):
        raise SystemExit(f"make_pasted: {src}: expected ref/i.jpg and query/i.jpg pairs")
    out_dir = prepare_out(out_dir, force)
    rng = np.random.default_rng([seed, SOURCE_ID["gardenspoint"], 0])
    map_size = None
    for i, p in enumerate(refs):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"make_pasted: cannot read {p}")
        if map_size is None:
            map_size = img.shape[:2]
        elif img.shape[:2] != map_size:
            raise SystemExit(f"make_pasted: {p}: size differs from the first night image")
        shutil.copyfile(p, out_dir / "images" / f"{i:06d}.jpg")
    tasks, info, query_sizes = [], [], set()
    for i, p in enumerate(refs):
        day = days[int(p.stem)]
        frame = cv2.imread(str(day), cv2.IMREAD_COLOR)
        if frame is None:
            raise SystemExit(f"make_pasted: cannot read {day}")
        if query_size == "map" and frame.shape[:2] != map_size:
            frame = cv2.resize(frame, (map_size[1], map_size[0]), interpolation=cv2.INTER_AREA)
        query_sizes.add(f"{frame.shape[1]}x{frame.shape[0]}")
        img, boxes, objs = paste_objects(rng, frame, photos)
        name = f"query/{i:06d}.png"
        cv2.imwrite(str(out_dir / name), img)
        tasks.append({"query": name, "query_frame": i, "changes": boxes})
        info.append({"query": name, "source_day": f"query/{day.name}", "night_pair": f"ref/{p.name}",
                     "objects": objs})
    meta = {"source": "gardenspoint-mini", "seed": seed, "query_size": query_size}
    finish(out_dir, 0, tasks, info, meta,
           f"{len(refs)} map frames {map_size[1]}x{map_size[0]} (night), queries {', '.join(sorted(query_sizes))} (day)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder (kitti: OUT/kitti_seqN)")
    ap.add_argument("--source", required=True, choices=["kitti", "gardenspoint"])
    ap.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    ap.add_argument("--shared", default=str(default_shared()), help="the shared data folder (default ../shared/data)")
    ap.add_argument("--sequence", type=int, choices=[1, 2], help="kitti: make only this sequence (default both)")
    ap.add_argument("--step", type=int, default=1, help="kitti: every STEP-th frame is a query (default 1)")
    ap.add_argument("--query-size", choices=["own", "map"], default="own",
                    help="gardenspoint: keep the day images at their own size (960x540, default) or "
                         "resize them to the map's (640x360) before pasting; `changedet evaluate` "
                         "needs queries of the map's size")
    ap.add_argument("--force", action="store_true", help="replace a previous output in --out")
    a = ap.parse_args(argv)
    if a.seed < 0:
        ap.error("--seed must be >= 0")
    if a.step < 1:
        ap.error("--step must be >= 1")
    shared = pathlib.Path(a.shared)
    if not shared.is_dir():
        raise SystemExit(f"make_pasted: shared data folder {shared} not found (--shared)")
    photos = load_photos()
    out = pathlib.Path(a.out)
    if a.source == "kitti":
        for s in ([a.sequence] if a.sequence else [1, 2]):
            make_kitti(shared, out / f"kitti_seq{s}", s, a.seed, a.step, photos, a.force)
    else:
        make_gardenspoint(shared, out, a.seed, photos, a.force, a.query_size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
