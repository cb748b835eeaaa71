"""The ego-motion API as a notebook user calls it: odometry on KITTI, curvature, flags, keyframes."""
import json
import subprocess

import numpy as np
import pytest

import changedet as cd


def rot_err_deg(Ra, Rb):
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_options_defaults_and_errors():
    o = cd.EgoMotionOptions()
    # SPEC.md's keyframe step is 10; changedet's default is 5 (docs/scoring.md)
    assert o.curvature_window == 10 and o.curvature_threshold_deg == 5.0 and o.keyframe_step == 5
    assert o.keyframe_mode == cd.KeyframeMode.EVERY_N
    o2 = cd.EgoMotionOptions(curvature_window=6, keyframe_mode=cd.KeyframeMode.TRACK_SURVIVAL)
    assert o2.curvature_window == 6 and o2.keyframe_mode == cd.KeyframeMode.TRACK_SURVIVAL
    with pytest.raises(ValueError, match="curvature_window"):
        cd.EgoMotionOptions(curvature_window=7)
    with pytest.raises(ValueError, match="unknown field 'bogus'"):
        cd.EgoMotionOptions(bogus=1)
    o.lk_window = 4
    with pytest.raises(ValueError, match="lk_window"):
        cd.KltTracker(o)


def test_curvature_of_a_turning_path():
    # constant 2 degree heading change per step: spread (L/2 - 1) * 2 = 8 degrees
    h = np.radians(np.arange(41) * 2.0)
    centers = np.cumsum(np.stack([np.sin(h), np.zeros_like(h), np.cos(h)], axis=1), axis=0)
    c = np.array(cd.curvature(centers, 10))
    assert c.shape == (41,)
    assert np.allclose(c[1:-1], 8.0, atol=0.2)
    poses = [cd.Pose(np.eye(3), p) for p in centers]
    assert np.allclose(cd.curvature(poses), c)
    with pytest.raises(ValueError, match="window L"):
        cd.curvature(centers, 3)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        cd.curvature(np.zeros((4, 2)), 10)
    r = cd.AnomalyEgoMotionFilter().evaluate(poses)
    assert r.flagged() == 41 and r.flagged_share() == 1.0


def test_keyframe_selector():
    ks = cd.KeyframeSelector()
    flags = [ks.add_frame(i, []) for i in range(25)]
    assert [i for i, f in enumerate(flags) if f] == [0, 5, 10, 15, 20] == ks.keyframes
    with pytest.raises(ValueError, match="frames must increase"):
        ks.add_frame(3, [])


def test_estimate_relative_motion_synthetic():
    K = cd.CameraIntrinsics(700, 700, 500, 300, 1000, 600)
    rng = np.random.default_rng(1)
    X = np.stack([rng.uniform(-10, 10, 300), rng.uniform(-2, 2, 300), rng.uniform(5, 40, 300)], axis=1)
    ang = np.radians(3.0)
    R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    t = np.array([0.1, 0.0, 1.0])
    Xb = (X - t) @ R  # camera B = A * [R|t]: X_b = R^T (X_a - t)
    proj = lambda P: np.stack([700 * P[:, 0] / P[:, 2] + 500, 700 * P[:, 1] / P[:, 2] + 300], axis=1)
    f = cd.estimate_relative_motion(proj(X).astype(np.float32), proj(Xb).astype(np.float32), K)
    assert f.status == cd.OdometryStatus.OK and f.status.label == "ok"
    assert rot_err_deg(f.R, R) < 0.05
    assert np.degrees(np.arccos(np.clip(f.t @ (t / np.linalg.norm(t)), -1, 1))) < 1.0
    still = cd.estimate_relative_motion(proj(X), proj(X), K)
    assert still.status == cd.OdometryStatus.STANDSTILL and np.all(still.t == 0)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        cd.estimate_relative_motion(np.zeros((5, 3)), np.zeros((5, 3)), K)


def test_odometry_on_kitti_sequence_2(shared_data):
    seq = cd.Sequence.open(str(shared_data / "kitti-vo-mini" / "KITTI_sequence_2"))
    vo = cd.VisualOdometry(seq.intrinsics())
    frames = vo.run(seq)
    assert len(frames) == len(seq) == 51
    gt = [seq.frame(i).pose for i in range(len(seq))]
    rel = cd.relative_motions(gt)
    ok = [f for f in frames if f.valid()]
    assert len(ok) >= 45
    rot = np.median([rot_err_deg(f.R, rel[f.index].R) for f in ok])
    tdir = np.median([np.degrees(np.arccos(np.clip(f.t @ rel[f.index].t / np.linalg.norm(f.t) /
                                                   np.linalg.norm(rel[f.index].t), -1, 1))) for f in ok])
    assert rot <= 0.15 and tdir <= 3.0
    # metric scale from the poses: the chained path ends near the GT end
    path = cd.chain_poses(frames, gt[0])
    assert np.linalg.norm(path[-1].t - gt[-1].t) < 0.1 * seq.path_length()
    # the turn is anomaly ego-motion; keyframes every 5 frames
    assert sum(f.anomaly for f in frames) >= 10
    assert [f.index for f in frames if f.keyframe] == list(range(0, 51, 5))
    tracks = vo.tracker.tracks
    assert max(t.length() for t in tracks) >= 10
    assert tracks[0].points.dtype == np.float32 and tracks[0].points.shape[1] == 2
    # the filter and the keyframe selector on their own agree with run()
    again, res = cd.AnomalyEgoMotionFilter().apply(frames)
    assert [f.anomaly for f in again] == [f.anomaly for f in frames]
    kf = cd.KeyframeSelector().select(tracks, len(frames))
    assert [i for i, k in enumerate(kf) if k] == list(range(0, 51, 5))


def test_degenerate_frames_never_raise(shared_data):
    seq = cd.Sequence.open(str(shared_data / "kitti-vo-mini" / "KITTI_sequence_1"))
    vo = cd.VisualOdometry(seq.intrinsics())
    img = seq.load_image(3, gray=True)
    out = [vo.process(img) for _ in range(10)]
    out.append(vo.process(np.zeros_like(img)))
    statuses = [f.status.label for f in out]
    assert statuses[0] == "first_frame" and set(statuses[1:10]) == {"standstill"} and statuses[10] == "blank"
    assert all(np.isfinite(f.R).all() and np.isfinite(f.t).all() for f in out)
    with pytest.raises(ValueError, match="uint8"):
        vo.process(img.astype(np.float32))
    with pytest.raises(ValueError, match="earlier frames"):
        vo.process(img[:100])


def test_save_and_load_odometry(tmp_path):
    f = cd.OdometryFrame()
    f.index, f.status, f.anomaly, f.curvature_deg = 4, cd.OdometryStatus.PURE_ROTATION, True, 7.5
    w = cd.MapFileWriter()
    cd.save_odometry(w, [cd.OdometryFrame(), f])
    w.write(str(tmp_path / "o.map"))
    back = cd.load_odometry(cd.MapFileReader(str(tmp_path / "o.map")))
    assert len(back) == 2 and back[1].status == cd.OdometryStatus.PURE_ROTATION and back[1].curvature_deg == 7.5


def test_cli_odometry_json(cli, shared_data, tmp_path):
    out = tmp_path / "odo.json"
    seq = shared_data / "kitti-vo-mini" / "KITTI_sequence_1"
    subprocess.run([cli, "odometry", "--sequence", str(seq), "--json", str(out)], check=True,
                   capture_output=True)
    j = json.loads(out.read_text())
    assert len(j["frames"]) == 51
    for key in ("index", "R", "t", "inliers", "tracks", "curvature_deg", "anomaly", "keyframe", "status"):
        assert key in j["frames"][1]
    assert len(j["frames"][1]["R"]) == 9 and len(j["frames"][1]["t"]) == 3
    assert j["frames"][1]["status"] == "ok"
    assert sum(f["anomaly"] for f in j["frames"]) <= 2
    bad = subprocess.run([cli, "odometry", "--sequence", str(seq), "--window", "7"], capture_output=True, text=True)
    assert bad.returncode == 2 and "curvature_window" in bad.stderr
    missing = subprocess.run([cli, "odometry", "--sequence", str(tmp_path / "nope")], capture_output=True, text=True)
    assert missing.returncode == 1
