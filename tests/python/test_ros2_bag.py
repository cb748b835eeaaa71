"""ROS 2 bags as sequences (docs/bags.md), opened the way a user does: a simulated sequence written
into MCAP files and rosbag2 .db3 files at test time (ros2_writer.py: a minimal MCAP writer after the
published format and Python's sqlite3, independent of the C++ reader) reads back as the same images,
and `map build` / `evaluate` on the bag give what they give on the folder. The committed MCAP
fixtures (tests/fixtures/ros2, written by @mcap/core) open from Python too."""
import pathlib
import shutil
import sys

import numpy as np
import pytest

import changedet as cd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import ros2_writer  # noqa: E402
from test_bag import (EVALUATE_KEYS, check_cli_topics, check_frames_like_the_folder, compare_maps,  # noqa: E402
                      evaluate_outputs, object_tasks, run, simulate_town)

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "ros2"


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    exe, root, data = simulate_town(tmp_path_factory, "ros2")
    bags = {
        "mcap": root / "town.mcap",            # the folder's own JPEG bytes, uncompressed chunks, summary
        "mcap_scan": root / "town_scan.mcap",  # no summary: a linear scan
        "db3": root / "town.db3",
        "folder_mcap": root / "town_bag",      # a rosbag2 folder (metadata.yaml + .mcap)
        "folder_db3": root / "town_db3_bag",
    }
    ros2_writer.write_mcap(data, bags["mcap"], encoding="file")
    ros2_writer.write_mcap(data, bags["mcap_scan"], encoding="file", summary=False)
    ros2_writer.write_db3(data, bags["db3"], encoding="file")
    ros2_writer.write_folder(data, bags["folder_mcap"], "mcap", encoding="file")
    ros2_writer.write_folder(data, bags["folder_db3"], "sqlite3", encoding="file")
    if ros2_writer.HAVE_LZ4:
        bags["mcap_lz4_mono8"] = root / "town_lz4.mcap"
        ros2_writer.write_mcap(data, bags["mcap_lz4_mono8"], encoding="mono8", compression="lz4", chunk_bytes=300000)
    return exe, data, bags


def test_ros2_bag_images_equal_the_folder(town):
    _, data, bags = town
    folder = cd.Sequence.open(str(data))
    for name, path in bags.items():
        def check_image(i, img, ref, gray):
            if gray or not name.endswith("mono8"):  # mono8: the grey pixels only
                assert np.array_equal(img, ref), (name, i, gray)

        check_frames_like_the_folder(cd.Sequence.open(str(path)), folder, "ros2_bag", check_image)


def test_map_build_from_a_ros2_bag_equals_the_folder(town, tmp_path):
    exe, data, bags = town
    maps = {}
    for name, src in (("folder", data), ("mcap", bags["mcap"]), ("db3", bags["db3"])):
        maps[name] = tmp_path / f"{name}.map"
        r = run(exe, "map", "build", "--sequence", src, "--out", maps[name])
        assert r.returncode == 0, r.stderr
    # As for ROS 1: every section equal but the frame table and the odometry (test_bag.compare_maps).
    for name in ("mcap", "db3"):
        compare_maps(exe, maps["folder"], maps[name])


def test_evaluate_on_a_ros2_bag_equals_the_folder(town, tmp_path):
    exe, data, bags = town
    tasks = object_tasks(data)
    out = evaluate_outputs(exe, (("folder", ["--dataset", data, "--tasks", tasks]),
                                 ("mcap", ["--dataset", bags["mcap"], "--tasks", tasks,
                                           "--topic", "/camera/image_raw/compressed"]),
                                 ("db3", ["--dataset", bags["folder_db3"], "--tasks", tasks])),
                           tmp_path)
    assert out["folder"]["tasks"] == 3 and out["folder"]["boxes"] > 0
    for name in ("mcap", "db3"):
        for key in EVALUATE_KEYS:
            assert out[name][key] == out["folder"][key], (name, key)
    r = run(exe, "evaluate", "--dataset", bags["mcap"])
    assert r.returncode == 2 and "--tasks" in r.stderr


def test_cli_topics_of_a_ros2_bag(town, tmp_path):
    exe, data, _ = town
    two = tmp_path / "two.mcap"
    ros2_writer.write_mcap(data, two, encoding="mono8", frames=8, extra_image_topic="/left/image_raw")
    check_cli_topics(exe, two, tmp_path)
    r = run(exe, "odometry", "--sequence", two, "--topic", "/left/image_raw", "--json", tmp_path / "o.json")
    assert r.returncode == 1 and "no intrinsics" in r.stderr  # no /left/camera_info


def test_mcap_fixtures_of_another_writer(tmp_path, tried):
    seq = cd.Sequence.open(str(FIXTURES / "zstd.mcap"))
    assert seq.kind == "ros2_bag" and len(seq) == 8 and seq.has_poses()
    assert seq.frame(0).timestamp == pytest.approx(100.5)
    img = seq.load_image(1)
    y, x = np.mgrid[0:48, 0:64]
    v = (x * 4 + y * 2 + 16) & 255
    assert np.array_equal(img, np.dstack([v, 255 - v, (x * y + 1) & 255]).astype(np.uint8))
    left = cd.Sequence.open(str(FIXTURES / "lz4.mcap"), topic="/camera/image_raw/compressed", pose_topic="none")
    assert len(left) == 8 and not left.has_poses() and left.intrinsics().fx == 50
    tried.rejects("Sequence.open (ROS 2 bag)", "two image topics, no topic", cd.IoError, "2 image topics",
                  lambda: cd.Sequence.open(str(FIXTURES / "lz4.mcap")))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((FIXTURES / "zstd.mcap").read_bytes()[:200])
    tried.rejects("Sequence.open (ROS 2 bag)", "an MCAP cut before its first image", cd.IoError, "no image topic",
                  lambda: cd.Sequence.open(str(cut)))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 8)
    tried.rejects("Sequence.open (ROS 2 bag)", "the magic then garbage", cd.IoError, "damaged MCAP",
                  lambda: cd.Sequence.open(str(junk)))
    shutil.copytree(FIXTURES / "folder", tmp_path / "folder")
    (tmp_path / "folder" / "folder_0.mcap").unlink()
    tried.rejects("Sequence.open (ROS 2 bag)", "a bag folder missing its file", cd.IoError, "not in the folder",
                  lambda: cd.Sequence.open(str(tmp_path / "folder")))
