"""changedet.sim as a notebook user would use it: render frames to numpy, simulate a
dataset folder, read its ground truth back."""
import json
import math
import subprocess

import numpy as np
import pytest

import changedet as cd

sim = cd.sim


def small(frames=20, mode="loop", w=160, h=120):
    o = sim.Options()
    o.width, o.height = w, h
    o.fx = o.fy = 795.0 * w / 1024
    o.frames = frames
    o.mode = mode
    return o


def test_render_frame_to_numpy():
    f = sim.render_frame(frame=3, width=160, height=120)
    img = f["image"]
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert f["depth"].dtype == np.float32 and f["depth"].shape == (120, 160)
    assert np.isinf(f["depth"]).any() and np.isfinite(f["depth"]).any()  # sky and scene
    ids = f["object_ids"]
    assert ids.dtype == np.int32
    for v in f["objects"]:
        assert (ids == v.id).sum() == v.pixels
        assert 0.0 <= v.occlusion <= 1.0
        assert v.class_name in ("car", "parked_car", "pedestrian")
    assert img.std() > 20  # textured, not flat


def test_simulator_poses_and_projection():
    s = sim.Simulator(small(frames=50, w=320, h=240))
    K = s.intrinsics()
    assert K.fx == pytest.approx(795.0 * 320 / 1024) and K.cx == 160
    p0, p1 = s.pose(0, 0), s.pose(0, 1)
    step = np.linalg.norm(p1.center() - p0.center())
    assert 0.2 < step < 0.5  # 4..10 m/s at 20 Hz
    f = s.render(0, 10)
    # a pixel's depth back-projects to a world point that projects back onto it
    ys, xs = np.nonzero(np.isfinite(f["depth"]))
    y, x = ys[len(ys) // 2], xs[len(xs) // 2]
    z = float(f["depth"][y, x])
    pc = np.array([(x - K.cx) / K.fx * z, (y - K.cy) / K.fy * z, z])
    pw = f["pose"].transform(pc)
    back = f["pose"].inverse().transform(pw)
    uv = K.project(back)
    assert abs(uv[0] - x) < 1e-6 and abs(uv[1] - y) < 1e-6
    kinds = {srf.kind for srf in s.surfaces()}
    assert {"facade", "road", "sidewalk", "tree", "pole"} <= kinds


def test_simulate_pair_dataset(tmp_path):
    o = small(frames=40, mode="pair", w=160, h=120)
    o.image_format = "png"
    o.task_step = 10
    calls = []
    st = sim.Simulator(o).write(str(tmp_path), progress=lambda d, t: calls.append((d, t)))
    assert st.traversals == 2 and st.frames == 80
    assert calls and calls[-1] == (80, 80)
    seq = cd.Sequence.open(str(tmp_path))
    assert len(seq) == 40 and seq.has_poses()
    assert (tmp_path / "query" / "000000.png").exists()
    tasks = json.loads((tmp_path / "tasks.json").read_text())
    assert tasks["exclusion"] == 0 and tasks["mode"] == "pair"
    for t in tasks["tasks"]:
        assert t["query"].startswith("query/") and len(t["query_pose"]) == 12
        assert len(t["changes"]) == len(t["change_ids"]) >= 1
    objects = json.loads((tmp_path / "objects.json").read_text())
    assert len(objects["frames"]) == 40 and len(objects["query_frames"]) == 40
    for frame in objects["frames"]:
        for ob in frame:
            assert set(ob) >= {"id", "class", "box", "dynamic", "occlusion"}


def test_bad_input_raises_value_error():
    o = small()
    o.frames = 0
    with pytest.raises(ValueError, match="frames"):
        sim.Simulator(o)
    with pytest.raises(ValueError, match="circle"):
        o.mode = "circle"
    s = sim.Simulator(small(frames=3))
    with pytest.raises(ValueError, match="frame 5"):
        s.render(0, 5)
    with pytest.raises(ValueError, match="gamma"):
        sim.Lighting(gamma=0)


def test_shadows_darken_without_changing_ground_truth():
    l = sim.Lighting(shadows=True)
    assert l.shadows and "shadows=True" in repr(l)
    assert [x.shadows for x in sim.default_lighting()] == [True, False, True, True]  # overcast: none
    o = small(frames=12, w=160, h=120)
    o.noise_sigma = 0
    o.lighting = [sim.Lighting(shadows=False)]
    a = sim.Simulator(o).render(0, 10)
    o.lighting = [l]
    s = sim.Simulator(o)
    assert s.lighting(0, 10).shadows
    b = s.render(0, 10)
    for key in ("depth", "object_ids", "surface_ids"):
        assert np.array_equal(a[key], b[key])
    ia, ib = a["image"].astype(int), b["image"].astype(int)
    assert (ib <= ia).all()  # shadows only take light away
    assert ((ib.sum(axis=2) < ia.sum(axis=2) - 20).mean()) > 0.05


def test_cli_simulate(cli, tmp_path):
    out = tmp_path / "town"
    r = subprocess.run([cli, "simulate", "--out", str(out), "--frames", "6", "--size", "160x120", "--json", "-"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] == 6
    assert len(list((out / "images").glob("*.jpg"))) == 6
    calib = (out / "calib.txt").read_text().split()
    assert float(calib[0]) == pytest.approx(795.0 * 160 / 1024)
    r = subprocess.run([cli, "simulate", "--out", str(out), "--size", "12x9"], capture_output=True, text=True)
    assert r.returncode == 2 and "--size" in r.stderr
    r = subprocess.run([cli, "simulate", "--out", str(out), "--frames", "2", "--size", "160x120", "--shadows", "off",
                        "--json", "-"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["shadows"] == "off"
    r = subprocess.run([cli, "simulate", "--out", str(out), "--shadows", "maybe"], capture_output=True, text=True)
    assert r.returncode == 2 and "--shadows" in r.stderr and len(r.stderr.strip().splitlines()) == 1
