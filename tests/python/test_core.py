"""The core API as a notebook user calls it."""
import numpy as np
import pytest

import changedet as cd


def test_version_matches_cpp():
    assert cd.__version__ == cd.version()
    assert cd.__version__.count(".") == 2


def test_pose_roundtrip_and_inverse():
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    p = cd.Pose(R, np.array([1.0, 2.0, 3.0]))
    q = p * p.inverse()
    assert np.allclose(q.R, np.eye(3)) and np.allclose(q.t, 0)
    assert p.rotation_deg() == pytest.approx(90.0)
    back = cd.Pose.from_row_major(p.to_row_major())
    assert np.allclose(back.matrix3x4(), p.matrix3x4())
    with pytest.raises(ValueError, match="non-finite"):
        cd.Pose.from_row_major([float("nan")] * 12)


def test_intrinsics_and_box():
    k = cd.CameraIntrinsics(700, 700, 320, 240, 640, 480)
    assert np.allclose(k.project(np.array([0.0, 0.0, 5.0])), [320, 240])
    with pytest.raises(ValueError, match="fx"):
        cd.CameraIntrinsics(-1, 1, 0, 0).check()
    b = cd.Box(0, 0, 10, 10)
    assert b.area() == 100 and b.contains(5, 5)
    assert b.iou(cd.Box(5, 0, 15, 10)) == pytest.approx(1 / 3)


def test_track_points_numpy():
    t = cd.Track()
    t.start_frame = 3
    t.points = np.array([[1, 2], [3, 4]], dtype=np.float32)
    assert t.end_frame() == 4 and t.points.shape == (2, 2)
    with pytest.raises(ValueError, match="float32"):
        t.points = np.array([[1, 2]], dtype=np.int64)


def test_kitti_sequence(shared_data):
    seq = cd.Sequence.open(str(shared_data / "kitti-vo-mini" / "KITTI_sequence_2"))
    assert seq.kind == "kitti" and len(seq) == 51 and seq.has_poses()
    assert seq.intrinsics().fx == pytest.approx(718.856)
    assert seq.path_length() == pytest.approx(51.8, abs=1.0)
    img = seq.load_image(0, gray=True)
    assert img.dtype == np.uint8 and img.shape == (376, 1241)


def test_map_file_roundtrip_and_corruption(tmp_path):
    w = cd.MapFileWriter()
    w.add_section("notes", b"hello map")
    path = str(tmp_path / "m.map")
    w.write(path)
    r = cd.MapFileReader(path)
    assert r.read("notes") == b"hello map"
    assert ("notes", 9) in r.sections()
    data = bytearray(open(path, "rb").read())
    data[48] ^= 0xFF  # first payload byte
    open(path, "wb").write(bytes(data))
    with pytest.raises(RuntimeError, match="notes"):
        cd.MapFileReader(path).read("notes")
    with pytest.raises(cd.IoError):
        cd.MapFileReader(str(tmp_path / "missing.map"))


def test_sequence_open_missing_raises(tmp_path):
    with pytest.raises(RuntimeError, match="no such file"):
        cd.Sequence.open(str(tmp_path / "nothing"))
