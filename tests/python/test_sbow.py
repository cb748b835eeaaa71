"""The SBoW change scorer as a notebook user calls it."""
import os
import pathlib

import numpy as np
import pytest

import changedet as cd

OPENCV_DATA = pathlib.Path("/usr/share/doc/opencv-doc/examples/data")


def load(path):
    """Gray uint8 image through changedet.Sequence (a one-image folder sequence)."""
    d = pathlib.Path(os.environ.get("CHANGEDET_TEST_TMP_DIR", "/tmp")) / "sbow_py_images" / (path.parent.name + "_" + path.stem)
    (d / "images").mkdir(parents=True, exist_ok=True)
    link = d / "images" / ("000000" + path.suffix)
    if not link.exists():
        link.symlink_to(path)
    return cd.Sequence.open(str(d)).load_image(0, gray=True)


def blobs(w=320, h=240, seed=7):
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 40, np.uint8)
    for _ in range(40):
        x, y, s = rng.integers(10, w - 40), rng.integers(10, h - 40), rng.integers(4, 30)
        img[y:y + s, x:x + s] = rng.integers(120, 255)
    return img


def test_detect_and_compute_shapes_and_errors():
    det = cd.HarrisLaplace()
    img = blobs()
    kps = det.detect(img)
    assert kps.dtype == np.float32 and kps.shape[1] == 4 and len(kps) > 20
    assert np.all(np.diff(kps[:, 3]) <= 0)  # strongest first
    kps2, desc = det.detect_and_compute(img)
    assert desc.shape == (len(kps2), 128) and desc.dtype == np.float32
    assert np.allclose(det.compute(img, kps2), desc)
    mask = np.zeros_like(img)
    mask[:, :160] = 255
    assert np.all(det.detect(img, mask)[:, 0] < 161)
    opts = cd.HarrisLaplaceOptions()
    opts.max_features = 5
    assert len(cd.HarrisLaplace(opts).detect(img)) == 5
    opts.alpha = 1.0
    with pytest.raises(ValueError, match="alpha"):
        cd.HarrisLaplace(opts)
    with pytest.raises(ValueError, match="uint8"):
        det.detect(img.astype(np.float32))
    with pytest.raises(ValueError, match="columns"):
        det.compute(img, np.zeros((3, 2), np.float32))


def test_repeatability_on_graf_beats_floor():
    if not (OPENCV_DATA / "graf1.png").exists():
        pytest.skip("opencv-doc data not found")
    g1, g3 = load(OPENCV_DATA / "graf1.png"), load(OPENCV_DATA / "graf3.png")
    H = np.array([[7.6285898e-01, -2.9922929e-01, 2.2567123e+02],
                  [3.3443473e-01, 1.0143901e+00, -7.6999973e+01],
                  [3.4663091e-04, -1.4364524e-05, 1.0]])  # H1to3p.xml
    det = cd.HarrisLaplace()
    k1, k3 = det.detect(g1), det.detect(g3)
    r = cd.repeatability(k1, k3, H, (g1.shape[1], g1.shape[0]), (g3.shape[1], g3.shape[0]))
    assert r.repeatability >= 0.33 and r.correspondences > 150
    same = cd.repeatability(k1, k1, np.eye(3), (800, 640), (800, 640))
    assert same.repeatability == pytest.approx(1.0)
    with pytest.raises(ValueError, match="3, 3"):
        cd.repeatability(k1, k3, np.eye(2), (800, 640), (800, 640))


def test_codes_projection_and_knn_match_brute_force():
    p = cd.RandomProjection(bits=64, seed=3)
    assert p.matrix.shape == (64, 128) and p.seed == 3
    assert np.array_equal(cd.RandomProjection(64, 3).matrix, p.matrix)
    rng = np.random.default_rng(0)
    x = rng.random((200, 128), dtype=np.float32)
    codes = p.project(x)
    assert len(codes) == 200 and codes.bits == 64
    packed = codes.to_numpy()
    assert packed.shape == (200, 8) and packed.dtype == np.uint8
    want = (x @ p.matrix.T > 0)
    bits = np.unpackbits(packed, axis=1, bitorder="little").astype(bool)
    assert np.array_equal(bits, want)
    # Many ties: codes from 3 distinct rows.
    tied = cd.BinaryCodes(packed[rng.integers(0, 3, 500)], 64)
    q = cd.BinaryCodes(packed[:20], 64)
    idx, dist = cd.hamming_knn(q, tied, k=10)
    bidx, bdist = cd.hamming_knn_brute_force(q, tied, k=10)
    assert np.array_equal(idx, bidx) and np.array_equal(dist, bdist)
    assert idx.shape == (20, 10) and np.all(np.diff(dist, axis=1) >= 0)
    assert cd.hamming(q, 0, q, 0) == 0
    with pytest.raises(ValueError, match="bits"):
        cd.RandomProjection(bits=8)
    with pytest.raises(ValueError, match="columns"):
        p.project(np.zeros((2, 64), np.float32))
    with pytest.raises(ValueError, match="k must be"):
        cd.hamming_knn(q, tied, k=0)


class ShiftPrior(cd.MotionAnomalyTest):
    """A toy motion prior written in Python: horizontal moves above 60 px are anomalous."""

    def is_anomalous(self, xq, yq, xr, yr, image_width):
        return abs(xq - xr) > 60


def test_gardens_point_day_query_against_night_references(shared_data, tmp_path):
    gp = shared_data / "gardenspoint-mini"
    ex = cd.FeatureExtractor(cd.RandomProjection(128))
    refs = []
    for i in range(4):
        f = ex.extract(load(gp / "ref" / f"{i}.jpg"), frame=10 * i)
        f.anomaly = i == 3
        refs.append(f)
    query, sift = ex.extract(load(gp / "query" / "1.jpg"), with_descriptors=True)
    assert sift.shape == (len(query), 128) and len(query) > 100

    # Save the keyframes as map sections and read one back lazily.
    w = cd.MapFileWriter()
    cd.save_keyframes(w, ex.projection, refs)
    assert "sbow.kf.20" in w.section_names()
    w.write(str(tmp_path / "m.map"))
    store = cd.KeyframeStore(cd.MapFileReader(str(tmp_path / "m.map")))
    assert [e.frame for e in store.entries] == [0, 10, 20, 30]
    assert store.entries[3].anomaly
    back = store.load(10)
    assert np.array_equal(back.codes.to_numpy(), refs[1].codes.to_numpy())
    # Stored as layout Packed: the keypoints quantize_keypoints gives, within its grid.
    assert store.entries[1].layout == cd.KeyframeLayout.Packed
    q = cd.ImageFeatures()
    q.image_width, q.image_height = refs[1].image_width, refs[1].image_height
    q.keypoints, q.codes = refs[1].keypoints, refs[1].codes
    assert cd.quantize_keypoints(q)
    assert np.array_equal(back.keypoints, q.keypoints)
    assert np.allclose(back.keypoints[:, :2], refs[1].keypoints[:, :2], atol=1 / 64)
    assert np.allclose(back.keypoints[:, 2], refs[1].keypoints[:, 2], rtol=0.022)
    # Float32 keeps them as they are.
    w32 = cd.MapFileWriter()
    cd.save_keyframes(w32, ex.projection, refs, layout=cd.KeyframeLayout.Float32)
    w32.write(str(tmp_path / "f32.map"))
    store32 = cd.KeyframeStore(cd.MapFileReader(str(tmp_path / "f32.map")))
    assert store32.entries[1].layout == cd.KeyframeLayout.Float32
    assert np.array_equal(store32.load(10).keypoints, refs[1].keypoints)
    with pytest.raises(RuntimeError, match="not an SBoW keyframe"):
        store.load(5)

    scores, stats = cd.score(query, refs)
    assert len(scores) == len(query) and stats.motion_tests == 0
    L = cd.likelihoods(scores)
    assert L.shape == (len(query), 4) and np.all(L[:, 3] >= 0)
    # Each result names the reference feature that explains it, at exactly that distance.
    for i, s in enumerate(scores[:50]):
        ref = refs[s.reference]
        assert s.reference_frame == ref.frame
        assert s.likelihood == s.hamming == cd.hamming(query.codes, i, ref.codes, s.reference_feature)

    with_prior, st = cd.score(query, refs, ShiftPrior())
    assert st.motion_tests > 0
    for a, b in zip(scores, with_prior):
        assert b.likelihood >= a.likelihood  # M only ever doubles a distance
        if b.anomalous_motion:
            assert b.reference_frame != 30  # the anomaly keyframe never gets M = 1
    opts = cd.ScorerOptions()
    opts.use_motion_prior = False
    off, st = cd.score(query, refs, ShiftPrior(), opts)
    assert st.motion_tests == 0
    assert [s.likelihood for s in off] == [s.likelihood for s in scores]

    img = load(gp / "query" / "1.jpg")
    out = cd.render_overlay(img, scores, [cd.Box(10, 10, 100, 100)])
    assert out.shape == img.shape + (3,) and out.dtype == np.uint8
    cd.write_overlay_png(str(tmp_path / "o.png"), img, scores)
    assert (tmp_path / "o.png").read_bytes()[:4] == b"\x89PNG"


def test_score_rejects_mismatched_codes():
    ex64 = cd.FeatureExtractor(cd.RandomProjection(64))
    ex128 = cd.FeatureExtractor(cd.RandomProjection(128))
    img = blobs()
    with pytest.raises(ValueError, match="128-bit"):
        cd.score(ex64.extract(img), [ex128.extract(img)])
    opts = cd.ScorerOptions()
    opts.k = 0
    with pytest.raises(ValueError, match="ScorerOptions.k"):
        cd.score(ex64.extract(img), [], None, opts)
