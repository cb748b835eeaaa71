"""ROS 1 bags as sequences (docs/bags.md): a simulated sequence written into bags by Debian's
python3-rosbag (bag_writer.py, independent of the C++ reader) reads back as the same images,
and `map build` / `evaluate` on the bag give what they give on the folder."""
import json
import os
import pathlib
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

import changedet as cd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import bag_writer  # noqa: E402

pytestmark = pytest.mark.skipif(not bag_writer.HAVE_ROSBAG,
                                reason="python3-rosbag is not installed (bash scripts/install-deps.sh)")


def run(cli, *args):
    return subprocess.run([cli, *map(str, args)], capture_output=True, text=True)


def simulate_town(tmp_path_factory, name):
    """The CLI and a simulated sequence of 60 frames (320x240, 5 fps, tasks every 6 frames) in a
    new temporary folder: (exe, folder, the sequence). Skips outside ctest. Used by
    test_ros2_bag.py too."""
    import os
    exe = os.environ.get("CHANGEDET_BIN")
    if not exe or not os.path.exists(exe):
        pytest.skip("CHANGEDET_BIN not set (run through ctest)")
    root = tmp_path_factory.mktemp(name)
    data = root / "town"
    r = run(exe, "simulate", "--out", data, "--frames", "60", "--size", "320x240", "--fps", "5",
            "--exclusion", "12", "--task-step", "6", "--seed", "5")
    assert r.returncode == 0, r.stderr
    return exe, root, data


def check_frames_like_the_folder(seq, folder, kind, check_image):
    """seq (a bag of `kind`) has the folder's frames, intrinsics, stamps and poses; frames 0, 17
    and the last go to check_image(i, seq's image, the folder's image, gray) with gray False, then
    True. Used by test_ros2_bag.py too."""
    assert seq.kind == kind and len(seq) == len(folder)
    assert seq.has_poses()
    k, f = seq.intrinsics(), folder.intrinsics()
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (f.fx, f.fy, f.cx, f.cy, f.width, f.height)
    for i in (0, 17, len(seq) - 1):
        assert seq.frame(i).timestamp == folder.frame(i).timestamp
        np.testing.assert_allclose(seq.frame(i).pose.matrix3x4(), folder.frame(i).pose.matrix3x4(), atol=1e-9)
        for gray in (False, True):
            check_image(i, seq.load_image(i, gray=gray), folder.load_image(i, gray=gray), gray)


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    exe, root, data = simulate_town(tmp_path_factory, "bag")
    bags = {}
    for enc in ("file", "png", "mono8", "bgr8", "jpeg"):
        bags[enc] = root / f"town_{enc}.bag"
        bag_writer.write_bag(data, bags[enc], encoding=enc, compression="lz4" if enc == "bgr8" else "none")
    return exe, data, bags


def test_bag_images_equal_the_folder(town):
    _, data, bags = town
    folder = cd.Sequence.open(str(data))
    for enc, path in bags.items():
        def check_image(i, img, ref, gray):
            if enc == "file":  # the folder's own JPEG bytes
                assert np.array_equal(img, ref)
            elif enc in ("png", "bgr8") and not gray:  # the folder's colour pixels
                assert np.array_equal(img, ref)
            elif enc == "mono8" and gray:
                assert np.array_equal(img, ref)
            elif enc == "jpeg" and not gray:  # lossy
                assert np.abs(img.astype(int) - ref).mean() < 3

        check_frames_like_the_folder(cd.Sequence.open(str(path)), folder, "bag", check_image)


def map_info(exe, path):
    r = run(exe, "map", "info", path, "--json", "-")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def compare_maps(exe, ref, other, allowed=("map.frames", "egomotion.odometry")):
    """The same frames, keyframes, words and parameters; every section byte for byte except the
    frame table, whose image paths are empty for a bag (its frames are no files), and the
    odometry, which records each frame's time in ms (two builds of the same folder differ there
    too) and, with poses, a metric scale from poses that went through a quaternion in the bag
    (equal to 1e-9, not to the last bit). Used by test_ros2_bag.py too."""
    ri, info = map_info(exe, ref), map_info(exe, other)
    for key in ("frames", "keyframes", "motion_words", "vocabulary_words", "parameters"):
        assert info[key] == ri[key], (other, key)
    a, b = cd.MapFileReader(str(ref)), cd.MapFileReader(str(other))
    names = [n for n, _ in a.sections()]
    assert names == [n for n, _ in b.sections()]
    differing = [n for n in names if a.read(n) != b.read(n)]
    assert set(differing) <= set(allowed) and "map.frames" in differing, (other, differing)
    return differing


def evaluate_outputs(exe, runs, tmp_path):
    """`evaluate --max-tasks 3 --json` of each (name, args) run: name -> its JSON."""
    out = {}
    for name, args in runs:
        r = run(exe, "evaluate", *args, "--max-tasks", "3", "--json", tmp_path / f"{name}.json")
        assert r.returncode == 0, r.stderr
        out[name] = json.loads((tmp_path / f"{name}.json").read_text())
    return out


EVALUATE_KEYS = ("tasks", "boxes", "iair", "iair_without_motion_prior", "localization")


def object_tasks(data, frames=(24, 36, 48)):
    """A tasks.json beside the simulated folder (whose own has no tasks: 60 frames are too few
    for a loop closure): the given frames as queries, every object box of the frame as a change.
    Returns its path."""
    objects = json.loads((data / "objects.json").read_text())["frames"]
    images = sorted((data / "images").iterdir())
    tasks = [{"query": f"images/{images[f].name}", "query_frame": f, "changes": [o["box"] for o in objects[f]]}
             for f in frames]
    assert all(t["changes"] for t in tasks)
    path = data / "object_tasks.json"
    path.write_text(json.dumps({"exclusion": 6, "tasks": tasks}))
    return path


def check_cli_topics(exe, two, tmp_path):
    """The CLI on a bag of two image topics (/camera/image_raw, /left/image_raw) of 8 frames."""
    r = run(exe, "odometry", "--sequence", two, "--json", tmp_path / "o.json")
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "2 image topics" in lines[0] and "/left/image_raw" in lines[0] and "--topic" in lines[0]
    r = run(exe, "odometry", "--sequence", two, "--topic", "/camera/image_raw", "--json", tmp_path / "o.json")
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "o.json").read_text())["frames"]) == 8
    r = run(exe, "vocab", "train", "--sequence", two, "--topic", "/nope", "--out", tmp_path / "v.voc")
    assert r.returncode == 1 and "/nope is not a topic" in r.stderr


def test_map_build_from_a_bag_equals_the_folder(town, tmp_path):
    exe, data, bags = town
    maps = {}
    for name, src in (("folder", data), ("file", bags["file"]), ("mono8", bags["mono8"])):
        maps[name] = tmp_path / f"{name}.map"
        r = run(exe, "map", "build", "--sequence", src, "--out", maps[name])
        assert r.returncode == 0, r.stderr
    # Without poses on both sides (a copy of the folder without poses.txt, the bag read with
    # pose_topic none), to compare the rest exactly.
    bare = tmp_path / "bare"
    shutil.copytree(data, bare)
    (bare / "poses.txt").unlink()
    maps["bare_folder"] = tmp_path / "bare_folder.map"
    maps["bare_file"] = tmp_path / "bare_file.map"
    for out, args in ((maps["bare_folder"], ["--sequence", bare]),
                      (maps["bare_file"], ["--sequence", bags["file"], "--pose-topic", "none"])):
        r = run(exe, "map", "build", *args, "--out", out)
        assert r.returncode == 0, r.stderr

    # The bag of the folder's own JPEG bytes: the same map.
    for ref, name in (("bare_folder", "bare_file"), ("folder", "file")):
        compare_maps(exe, maps[ref], maps[name])
    # The mono8 bag holds the folder's images decoded in grey: the same keyframes, but the BoLCF
    # and SBoW sections differ (a map build reads colour frames for them, and a grey frame made
    # colour is not the colour frame).
    mono, folder = map_info(exe, maps["mono8"]), map_info(exe, maps["folder"])
    assert (mono["frames"], mono["keyframes"]) == (folder["frames"], folder["keyframes"])


def test_evaluate_on_a_bag_equals_the_folder(town, tmp_path):
    exe, data, bags = town
    tasks = object_tasks(data)
    out = evaluate_outputs(exe, (("folder", ["--dataset", data, "--tasks", tasks]),
                                 ("bag", ["--dataset", bags["file"], "--tasks", tasks,
                                          "--topic", "/camera/image_raw/compressed"])), tmp_path)
    assert out["folder"]["tasks"] == 3 and out["folder"]["boxes"] > 0
    for key in EVALUATE_KEYS:
        assert out["bag"][key] == out["folder"][key], key
    r = run(exe, "evaluate", "--dataset", bags["file"])
    assert r.returncode == 2 and "--tasks" in r.stderr


def test_cli_topics(town, tmp_path):
    exe, data, bags = town
    two = tmp_path / "two.bag"
    bag_writer.write_bag(data, two, encoding="mono8", frames=8, extra_image_topic="/left/image_raw")
    check_cli_topics(exe, two, tmp_path)
    r = run(exe, "map", "build", "--sequence", data, "--topic", "/camera/image_raw", "--out", tmp_path / "x.map")
    assert r.returncode == 2 and "not a ROS bag" in r.stderr


def test_bad_bags(town, tmp_path, tried):
    exe, data, bags = town
    raw = bags["mono8"].read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(raw[: len(raw) // 3])
    tried.rejects("Sequence.open (bag)", "a bag cut to a third", cd.IoError, "truncated bag",
                  lambda: cd.Sequence.open(str(cut)))
    r = run(exe, "map", "build", "--sequence", cut, "--out", tmp_path / "x.map")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "cut.bag" in r.stderr
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    tried.rejects("Sequence.open (bag)", "the format line then garbage", cd.IoError, "damaged bag",
                  lambda: cd.Sequence.open(str(junk)))
    tried.rejects("Sequence.open", "a topic for a folder", ValueError, "for ROS bags",
                  lambda: cd.Sequence.open(str(data), topic="/camera/image_raw"))
    two = tmp_path / "two.bag"
    bag_writer.write_bag(data, two, encoding="mono8", frames=4, extra_image_topic="/left/image_raw")
    tried.rejects("Sequence.open (bag)", "two image topics, no topic", cd.IoError, "2 image topics",
                  lambda: cd.Sequence.open(str(two)))
    left = cd.Sequence.open(str(two), topic="/left/image_raw", pose_topic="none")
    assert len(left) == 4 and not left.has_poses() and left.intrinsics() is None
    step = tmp_path / "step.bag"
    bag_writer.write_bag(data, step, encoding="bgr8", frames=2, step_override=100)
    seq = cd.Sequence.open(str(step))
    tried.rejects("Sequence.load_image (bag)", "step 100 for a 320-pixel bgr8 row", cd.IoError, "step 100 is less",
                  lambda: seq.load_image(0))


def test_detect_stream_from_a_bag_equals_the_folder(town, tmp_path):
    """The online detector takes a bag as its stream: the bag of the folder's own JPEG bytes gives
    the folder's localization and change scores frame by frame."""
    exe, data, bags = town
    m = tmp_path / "town.map"
    assert run(exe, "map", "build", "--sequence", data, "--out", m).returncode == 0
    out = {}
    for name, source in (("folder", data), ("bag", bags["file"])):
        out[name] = tmp_path / f"{name}.jsonl"
        r = run(exe, "detect", "--map", m, "--stream", source, "--json-lines", out[name], "--no-odometry")
        assert r.returncode == 0, r.stderr
    folder = [json.loads(x) for x in out["folder"].read_text().splitlines()]
    bag = [json.loads(x) for x in out["bag"].read_text().splitlines()]
    assert len(bag) == len(folder) == 60
    for a, b in zip(folder, bag):
        for key in ("index", "timestamp", "localization", "confidence", "lost", "references", "regions"):
            assert a[key] == b[key], key
        assert [f["likelihood"] for f in a["features"]] == [f["likelihood"] for f in b["features"]]
    r = run(exe, "detect", "--map", m, "--stream", bags["file"], "--topic", "/nope", "--json-lines", "-")
    assert r.returncode == 1 and "/nope" in r.stderr


def test_tasks_name_queries_by_bag_topic_and_stamp(town, tmp_path):
    """A tasks.json whose queries are image messages of a bag (query = the bag, query_topic,
    query_stamp) evaluates as the tasks naming the same images as files."""
    exe, data, bags = town
    by_file = object_tasks(data)
    tasks = json.loads(by_file.read_text())
    topic = "/camera/image_raw/compressed"
    rel = os.path.relpath(bags["file"], data)
    for t in tasks["tasks"]:
        frame = int(pathlib.Path(t["query"]).stem)  # the bag's header stamps are the frame numbers
        t.update(query=rel, query_topic=topic, query_stamp=float(frame))
    by_stamp = data / "tasks_by_stamp.json"
    by_stamp.write_text(json.dumps(tasks))
    out = evaluate_outputs(exe, (("files", ["--dataset", data, "--tasks", by_file]),
                                 ("stamps", ["--dataset", data, "--tasks", by_stamp])), tmp_path)
    assert out["files"]["tasks"] == 3 and out["files"]["boxes"] > 0
    for key in EVALUATE_KEYS:
        assert out["stamps"][key] == out["files"][key], key
    # detect --tasks reads the task's query the same way.
    m = tmp_path / "town.map"
    assert run(exe, "map", "build", "--sequence", data, "--out", m).returncode == 0
    det = {}
    for name, f in (("files", by_file), ("stamps", by_stamp)):
        r = run(exe, "detect", "--map", m, "--tasks", f, "--task", 1, "--json", tmp_path / f"{name}.json")
        assert r.returncode == 0, r.stderr
        det[name] = json.loads((tmp_path / f"{name}.json").read_text())
    assert det["stamps"]["features"] == det["files"]["features"]
    # A stamp with no image within 1 ms, and a topic the bag does not have: one error line, exit 1.
    for change, words in (({"query_stamp": 36.5}, ["no image at stamp 36.5 s", topic, "nearest is at 36 s"]),
                          ({"query_topic": "/nope"}, ["/nope"])):
        bad = json.loads(by_stamp.read_text())
        bad["tasks"][1].update(change)
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        r = run(exe, "evaluate", "--dataset", data, "--tasks", tmp_path / "bad.json", "--max-tasks", "3")
        errors = [line for line in r.stderr.splitlines() if "error:" in line]  # (the other line: a warning)
        assert r.returncode == 1 and len(errors) == 1 and all(w in errors[0] for w in words), r.stderr
    # query_topic alone (without query_stamp) is a file error.
    bad = json.loads(by_file.read_text())
    bad["tasks"][0]["query_topic"] = topic
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    r = run(exe, "evaluate", "--dataset", data, "--tasks", tmp_path / "bad.json")
    assert r.returncode == 1 and "query_topic without query_stamp" in r.stderr
