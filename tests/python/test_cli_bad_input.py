"""Bad input through the `changedet` program (issue #9): missing and corrupt files, unwritable
outputs, bad values, boxes outside the image. INTERFACES.md: exit 2 on bad usage, exit 1 on a
runtime error, with one line on stderr naming the file or value; never a crash, never a
half-written file. Every input tried is listed at the end of the run ("[tried]" lines)."""
import json
import struct
import subprocess
import zlib

import numpy as np
import pytest

import changedet as cd


def write_png(path, a):
    """A PNG of a uint8 or uint16 array, (H, W) gray or (H, W, 3) BGR (no OpenCV in Python)."""
    a = np.asarray(a)
    color = a.ndim == 3
    if color:
        a = a[:, :, ::-1]  # BGR -> RGB
    depth = 16 if a.dtype == np.uint16 else 8
    rows = a.astype(">u2" if depth == 16 else np.uint8).reshape(a.shape[0], -1).tobytes()
    stride = len(rows) // a.shape[0]
    raw = b"".join(b"\0" + rows[i * stride:(i + 1) * stride] for i in range(a.shape[0]))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", a.shape[1], a.shape[0], depth, 2 if color else 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) +
                     chunk(b"IEND", b""))


def run(cli, *args):
    return subprocess.run([cli, *map(str, args)], capture_output=True, text=True, timeout=600)


def fails(tried, cli, what, code, needle, *args):
    """The command exits with `code` and one stderr line that contains `needle`."""
    r = run(cli, *args)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == code, (what, r.returncode, r.stderr)
    assert len(lines) == 1, (what, r.stderr)
    assert needle in lines[0], (what, needle, lines[0])
    cmd = " ".join(a for a in map(str, args[:2]) if not a.startswith("-"))
    tried.ok(f"changedet {cmd}", what, f"exit {code}: {lines[0]}")
    return r


@pytest.fixture(scope="module")
def street(small_map):
    data, path = small_map
    return data, path, data / "images" / "000030.png"


def test_missing_files(cli, street, tmp_path, tried):
    data, m, img = street
    nope = tmp_path / "nope"
    fails(tried, cli, "missing map file", 1, "nope.map", "map", "info", tmp_path / "nope.map")
    fails(tried, cli, "missing map file", 1, "nope.map", "detect", "--map", tmp_path / "nope.map", "--image", img)
    fails(tried, cli, "missing image file", 1, "nope.png", "detect", "--map", m, "--image", tmp_path / "nope.png")
    fails(tried, cli, "missing map file", 1, "nope.map", "localize", "--map", tmp_path / "nope.map", "--image", img)
    fails(tried, cli, "missing image file", 1, "nope.png", "localize", "--map", m, "--image", tmp_path / "nope.png")
    fails(tried, cli, "missing sequence folder", 1, str(nope), "map", "build", "--sequence", nope, "--out",
          tmp_path / "x.map")
    fails(tried, cli, "missing sequence folder", 1, str(nope), "odometry", "--sequence", nope)
    fails(tried, cli, "missing sequence folder", 1, str(nope), "vocab", "train", "--sequence", nope, "--out",
          tmp_path / "v.bin")
    fails(tried, cli, "missing tasks.json", 1, "tasks.json", "evaluate", "--dataset", nope)
    fails(tried, cli, "missing --config file", 1, "none.yaml", "map", "build", "--sequence", data, "--out",
          tmp_path / "x.map", "--config", tmp_path / "none.yaml")
    fails(tried, cli, "missing --vocabulary file", 1, "none.bin", "map", "build", "--sequence", data, "--out",
          tmp_path / "x.map", "--vocabulary", tmp_path / "none.bin")
    assert not list(tmp_path.iterdir())


def test_corrupt_and_odd_images(cli, street, tmp_path, tried):
    data, m, img = street
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    fails(tried, cli, "corrupt PNG", 1, "junk.png", "detect", "--map", m, "--image", junk)
    (tmp_path / "junk.map").write_bytes(b"CHGDMAP\0" + b"\xff" * 200)
    fails(tried, cli, "corrupt map (bad header CRC)", 1, "junk.map", "detect", "--map", tmp_path / "junk.map",
          "--image", img)
    big = tmp_path / "big.png"
    write_png(big, np.full((480, 640, 3), 90, np.uint8))
    # Another size than the map's: resized internally, positions in the query's own pixels.
    r = run(cli, "detect", "--map", m, "--image", big, "--json", "-")
    assert r.returncode == 0, r.stderr
    assert all(f["x"] < 640 and f["y"] < 480 for f in json.loads(r.stdout)["features"])
    # A 16-bit PNG is read as 8-bit BGR (imread scales it): accepted.
    deep = tmp_path / "deep.png"
    src = cd.Sequence.open(str(data)).load_image(30)
    write_png(deep, src.astype(np.uint16) * 257)
    r = run(cli, "detect", "--map", m, "--image", deep, "--json", "-")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["features"]
    tried.ok("changedet detect", "16-bit PNG", "read as 8-bit BGR (imread scales by 1/256): exit 0")


def test_unwritable_outputs(cli, street, tmp_path, tried):
    data, m, img = street
    missing_dir = tmp_path / "no" / "such"
    # map build refuses before the build (it would take minutes on a real route).
    r = fails(tried, cli, "--out in a missing folder", 1, "no/such/x.map", "map", "build", "--sequence", data,
              "--out", missing_dir / "x.map")
    fails(tried, cli, "--out is a folder", 1, "folder", "map", "build", "--sequence", data, "--out", tmp_path)
    fails(tried, cli, "--json in a missing folder", 1, "no/such/d.json", "detect", "--map", m, "--image", img,
          "--json", missing_dir / "d.json")
    fails(tried, cli, "--overlay in a missing folder", 1, "no/such/o.png", "detect", "--map", m, "--image", img,
          "--overlay", missing_dir / "o.png")
    fails(tried, cli, "--json under /proc", 1, "/proc/", "localize", "--map", m, "--image", img, "--json",
          "/proc/changedet/l.json")
    fails(tried, cli, "--json in a missing folder", 1, "no/such/i.json", "map", "info", m, "--json",
          missing_dir / "i.json")
    fails(tried, cli, "--save-map in a missing folder", 1, "no/such/s.map", "evaluate", "--dataset", data, "--map",
          m, "--save-map", missing_dir / "s.map")
    fails(tried, cli, "--out in a missing folder", 1, "no/such/v.bin", "vocab", "train", "--sequence", data,
          "--out", missing_dir / "v.bin")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    tried.fixed("The CLI found an unwritable --out/--json/--overlay/--save-map only after the computation (map "
                "build: after the whole build): now checked before the command runs, exit 1 naming the path")


def test_bad_values(cli, street, tmp_path, tried):
    data, m, img = street
    fails(tried, cli, "--top 0", 2, "--top", "detect", "--map", m, "--image", img, "--top", "0")
    fails(tried, cli, "--top abc", 2, "abc", "localize", "--map", m, "--image", img, "--top", "abc")
    fails(tried, cli, "--top -3", 2, "-3", "localize", "--map", m, "--image", img, "--top", "-3")
    fails(tried, cli, "--top 99999999999", 2, "99999999999", "localize", "--map", m, "--image", img, "--top",
          "99999999999")
    fails(tried, cli, "--set B=7", 2, "bits", "map", "build", "--sequence", data, "--out", tmp_path / "x.map",
          "--set", "B=7")
    fails(tried, cli, "--set unreadable_frames=maybe", 2, "maybe", "map", "build", "--sequence", data, "--out",
          tmp_path / "x.map", "--set", "unreadable_frames=maybe")
    fails(tried, cli, "--set R=nan", 2, "nan", "map", "build", "--sequence", data, "--out", tmp_path / "x.map",
          "--set", "R=nan")
    fails(tried, cli, "--size 0x0", 2, "0x0", "simulate", "--out", tmp_path / "s", "--size", "0x0")
    fails(tried, cli, "--size 20000x20000", 2, "20000x20000", "simulate", "--out", tmp_path / "s", "--size",
          "20000x20000")
    fails(tried, cli, "--frames -5", 2, "-5", "simulate", "--out", tmp_path / "s", "--frames", "-5")
    fails(tried, cli, "--radius 0", 2, "--radius", "evaluate", "--dataset", data, "--map", m, "--radius", "0")
    fails(tried, cli, "--task 5 of a 1-task file", 2, "out of range", "detect", "--map", m, "--tasks",
          write_tasks(tmp_path, [[10, 10, 50, 50]]), "--task", "5")
    assert not (tmp_path / "x.map").exists() and not (tmp_path / "s").exists()


def write_tasks(folder, boxes, query_frame=30):
    t = folder / "tasks.json"
    t.write_text(json.dumps({"exclusion": 5, "tasks": [
        {"query": "images/000030.png", "query_frame": query_frame, "changes": boxes}]}))
    return t


def test_tasks_with_boxes_outside_the_image(cli, street, tmp_path, tried):
    data, m, img = street
    # tasks.json sits next to images/ for the query path: a copy of the dataset's layout.
    ds = tmp_path / "ds"
    (ds / "images").mkdir(parents=True)
    (ds / "images" / "000030.png").write_bytes(img.read_bytes())
    tasks = write_tasks(ds, [[-100, -100, -10, -10], [300, 200, 5000, 5000], [20, 20, 120, 100]])
    overlay = tmp_path / "o.png"
    r = run(cli, "detect", "--map", m, "--tasks", tasks, "--task", "0", "--overlay", overlay, "--json", "-")
    assert r.returncode == 0, r.stderr
    assert overlay.stat().st_size > 1000
    tried.ok("changedet detect", "--tasks with boxes partly and wholly outside the image",
             "exit 0; boxes clipped for the overlay, the outside one dropped")
    r = run(cli, "evaluate", "--dataset", ds, "--tasks", tasks, "--map", m, "--json", "-")
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    assert ev["boxes"] == 2 and ev["boxes_dropped"] == 1
    tried.ok("changedet evaluate", "tasks.json with a box wholly outside the image",
             "exit 0; boxes 2, boxes_dropped 1 in the JSON")
    fails(tried, cli, "task query_frame beyond the map", 1, "beyond the map", "evaluate", "--dataset", ds, "--tasks",
          write_tasks(ds, [[20, 20, 120, 100]], query_frame=100000), "--map", m)
    (ds / "tasks.json").write_text('{"tasks": [{"query": "images/000030.png", "query_frame": 30, '
                                   '"changes": [[50, 50, 10, 10]]}]}')
    fails(tried, cli, "tasks.json with an inverted box", 1, "inverted", "evaluate", "--dataset", ds, "--map", m)
    (ds / "tasks.json").write_text('{"tasks": [')
    fails(tried, cli, "truncated tasks.json", 1, "tasks.json", "evaluate", "--dataset", ds, "--map", m)


def test_map_build_with_an_unreadable_frame(cli, street, tmp_path, tried):
    data, _, _ = street
    seq = tmp_path / "seq"
    (seq / "images").mkdir(parents=True)
    for f in sorted((data / "images").iterdir())[:16]:
        (seq / "images" / f.name).write_bytes(f.read_bytes())
    (seq / "calib.txt").write_text((data / "calib.txt").read_text())
    (seq / "images" / "000009.png").write_bytes(b"garbage")
    small = ["--set", "N=200,rounds=1,words=20,vocab=32"]
    out = tmp_path / "m.map"
    fails(tried, cli, "sequence with a corrupt image (default: fail)", 1, "000009.png", "map", "build",
          "--sequence", seq, "--out", out, *small)
    assert not out.exists()
    r = run(cli, "map", "build", "--sequence", seq, "--out", out, "--skip-unreadable", *small)
    assert r.returncode == 0, r.stderr
    assert "skipped 1 unreadable frame" in r.stderr and "000009.png" in r.stderr
    info = json.loads(run(cli, "map", "info", out, "--json", "-").stdout)
    assert info["frames"] == 15
    tried.ok("changedet map build", "sequence with a corrupt image, --skip-unreadable",
             "exit 0; 15 of 16 frames; stderr names the skipped file")
