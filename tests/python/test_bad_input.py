"""Bad input through the Python API (issue #9): wrong dtypes, shapes, memory layouts, NaN/Inf,
empty, tiny and huge images, missing files. Each gets ValueError or RuntimeError (IoError is a
RuntimeError) with a message naming the value, or a documented behaviour checked here. Every
input tried is listed at the end of the run ("[tried]" lines, docs/reliability.md)."""
import numpy as np
import pytest

import changedet as cd

# Arrays every image entry point refuses, with what the message must name.
BAD_IMAGES = [
    ("float32 image", lambda: np.zeros((64, 64), np.float32), "uint8"),
    ("float64 BGR image", lambda: np.zeros((64, 64, 3), np.float64), "uint8"),
    ("uint16 image", lambda: np.zeros((64, 64), np.uint16), "uint16"),
    ("bool image", lambda: np.zeros((64, 64), bool), "bool"),
    ("int64 image", lambda: np.zeros((64, 64), np.int64), "int64"),
    ("(H, W, 2) image", lambda: np.zeros((64, 64, 2), np.uint8), "shape"),
    ("(H, W, 5) image", lambda: np.zeros((64, 64, 5), np.uint8), "shape"),
    ("4-D array", lambda: np.zeros((2, 64, 64, 3), np.uint8), "ndim 4"),
    ("1-D array", lambda: np.zeros(64, np.uint8), "ndim 1"),
    ("empty (0, 20) image", lambda: np.zeros((0, 20), np.uint8), "empty"),
    # np.zeros maps the pages lazily: nothing is touched unless the size check is missing.
    ("20000x20000 image", lambda: np.zeros((20000, 20000), np.uint8), "20000x20000"),
    ("20000x20000 Fortran-order image", lambda: np.zeros((20000, 20000), np.uint8, order="F"), "20000x20000"),
]


def refuses_bad_images(tried, entry, fn):
    for name, make, match in BAD_IMAGES:
        tried.rejects(entry, name, ValueError, match, lambda: fn(make()))
    # Not an array at all: the binding's signature refuses it (TypeError naming the types).
    for name, value in [("a nested list", [[1, 2], [3, 4]]), ("a string", "image.png"), ("None", None)]:
        tried.rejects(entry, name, TypeError, "incompatible function arguments", lambda: fn(value))


@pytest.fixture(scope="module")
def street(small_map):
    data, path = small_map
    det = cd.ChangeDetector.load(str(path))
    seq = cd.Sequence.open(str(data))
    return det, seq


def layouts(img):
    """The same image as a Fortran-order copy, a strided view and a view with negative strides."""
    big = np.zeros((img.shape[0] * 2,) + img.shape[1:], np.uint8)
    big[::2] = img
    flipped = np.ascontiguousarray(img[::-1])
    assert flipped[::-1].strides[0] < 0
    return [("Fortran-order array", np.asfortranarray(img)),
            ("strided view (every other row)", big[::2]),
            ("negative strides (a flipped copy, flipped back)", flipped[::-1])]


def test_facade_images(street, tried):
    det, seq = street
    img = seq.load_image(30)
    refuses_bad_images(tried, "ChangeDetector.detect", det.detect)
    refuses_bad_images(tried, "ChangeDetector.localize", det.localize)
    tried.fixed("Python image arguments were copied to C order (a 20000x20000 Fortran-order array: 400 MB) before "
                "any size check: now the size limit is checked on the array's shape first")
    tried.rejects("ChangeDetector.detect", "1x1 image", ValueError, "1x1",
                  lambda: det.detect(np.zeros((1, 1, 3), np.uint8)))
    # Another size is resized to the map's internally, results in the query's own pixels.
    big = det.detect(np.ascontiguousarray(np.kron(img, np.ones((2, 2, 1), np.uint8))))
    assert big.image_size == (2 * img.shape[1], 2 * img.shape[0])
    tried.rejects("ChangeDetector.localize", "top_r = -1", ValueError, "-1", lambda: det.localize(img, -1))
    base = det.detect(img)
    assert len(base) > 10
    for name, arr in layouts(img):
        r = det.detect(arr)
        assert r.references == base.references, name
        assert np.array_equal(r.likelihood, base.likelihood), name
        tried.ok("ChangeDetector.detect", name, "the same result as the C-order array")
    bgra = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], axis=2)
    assert np.array_equal(det.detect(bgra).likelihood, base.likelihood)
    tried.ok("ChangeDetector.detect", "(H, W, 4) BGRA image", "the same result as BGR")
    gray = np.ascontiguousarray(img.mean(axis=2).astype(np.uint8))
    assert len(det.detect(gray[:, :, None])) == len(det.detect(gray))
    tried.ok("ChangeDetector.detect", "(H, W, 1) image", "treated as gray (H, W)")
    for name, arr in [("all-black frame", np.zeros_like(img)), ("saturated frame", np.full_like(img, 255))]:
        r = det.detect(arr)
        assert len(r) == 0 and len(r.localization) > 0
        assert all(np.isfinite(distance) for _, distance in r.localization)
        tried.ok("ChangeDetector.detect", name, "no features; finite localization distances")


def test_component_images(tried):
    ex = cd.LocalFeatureExtractor.create()
    refuses_bad_images(tried, "LocalFeatureExtractor.extract", ex.extract)
    tracker = cd.KltTracker()
    refuses_bad_images(tried, "KltTracker.process", tracker.process)
    fx = cd.FeatureExtractor()
    refuses_bad_images(tried, "FeatureExtractor.extract", fx.extract)
    hl = cd.HarrisLaplace()
    refuses_bad_images(tried, "HarrisLaplace.detect", hl.detect)
    rng = np.random.default_rng(1)
    img = (rng.random((120, 160)) * 255).astype(np.uint8)
    ref = ex.extract(img).descriptors
    for name, arr in [("Fortran-order array", np.asfortranarray(img)), ("strided view", np.repeat(img, 2, axis=1)[:, ::2])]:
        assert np.array_equal(ex.extract(arr).descriptors, ref), name
        tried.ok("LocalFeatureExtractor.extract", name, "the same descriptors as the C-order array")
    d = ex.extract(np.zeros((1, 1), np.uint8)).descriptors
    assert d.shape == (169, 128) and np.all(np.isfinite(d))
    tried.ok("LocalFeatureExtractor.extract", "1x1 image", "169 finite descriptors")
    tried.rejects("FeatureExtractor.extract", "1x1 image", ValueError, "too small",
                  lambda: fx.extract(np.zeros((1, 1), np.uint8)))


def test_descriptors_and_points(tried):
    rng = np.random.default_rng(2)
    train = rng.random((200, 8)).astype(np.float32)
    opts = cd.VocabularyOptions()
    opts.words, opts.branching = 16, 4
    vocab, _ = cd.Vocabulary.train(train, opts)
    nan = train.copy()
    nan[3, 3] = np.nan
    inf = train.copy()
    inf[4, 1] = np.inf
    tried.rejects("Vocabulary.train", "NaN descriptor", ValueError, "NaN", lambda: cd.Vocabulary.train(nan, opts))
    tried.rejects("Vocabulary.encode", "Inf descriptor", ValueError, "Inf", lambda: vocab.encode(inf))
    tried.rejects("Vocabulary.encode", "float64 descriptors", ValueError, "float32",
                  lambda: vocab.encode(train.astype(np.float64)))
    tried.rejects("Vocabulary.encode", "1-D array", ValueError, "2-D", lambda: vocab.encode(train[0]))
    tried.rejects("Vocabulary.encode", "9 columns for a 8-D vocabulary", ValueError, "9",
                  lambda: vocab.encode(np.zeros((3, 9), np.float32)))
    assert np.array_equal(vocab.encode(np.asfortranarray(train)), vocab.encode(train))
    assert np.array_equal(vocab.encode(train[::2]), vocab.encode(np.ascontiguousarray(train[::2])))
    tried.ok("Vocabulary.encode", "Fortran-order and strided descriptors", "the same codes as C-order copies")
    index = cd.BolcfIndex(vocab)
    tried.rejects("BolcfIndex.add", "word code 2^20", ValueError, "2\\^20", lambda: index.add(0, [1 << 20]))
    tried.rejects("BolcfIndex.add", "word code -1", ValueError, "-1", lambda: index.add(0, [-1]))
    index.add_descriptors(0, train[:50])
    tried.rejects("BolcfIndex.query", "top_r = 0", ValueError, "top_r", lambda: index.query(train[:5], top_r=0))

    p = cd.RandomProjection(128)
    d = np.full((4, 128), 0.1, np.float32)
    d[1, 7] = np.nan
    tried.rejects("RandomProjection.project", "NaN descriptor", ValueError, "NaN", lambda: p.project(d))
    tried.rejects("RandomProjection.project", "64 columns", ValueError, "64",
                  lambda: p.project(np.zeros((4, 64), np.float32)))

    words = np.array([[10, 10, 12, 10], [50, 50, 55, 52]], np.float32)
    v = cd.MotionVocabulary(words, 640)
    tried.rejects("MotionVocabulary", "NaN word", ValueError, "finite",
                  lambda: cd.MotionVocabulary(np.array([[np.nan, 0, 0, 0]], np.float32), 640))
    tried.rejects("MotionVocabulary.nearest_distance", "NaN motion", ValueError, "finite",
                  lambda: v.nearest_distance(np.array([np.nan, 1, 1, 1], np.float32), 640))
    tried.rejects("MotionVocabulary", "(N, 3) words", ValueError, "4",
                  lambda: cd.MotionVocabulary(np.zeros((2, 3), np.float32), 640))

    cam = cd.CameraIntrinsics(256, 256, 160, 120, 320, 240)
    pts = (rng.random((40, 2)) * 200).astype(np.float32)
    bad = pts.copy()
    bad[5, 0] = np.inf
    tried.rejects("estimate_relative_motion", "Inf point", ValueError, "non-finite",
                  lambda: cd.estimate_relative_motion(pts, bad, cam))
    tried.rejects("estimate_relative_motion", "(N, 3) points", ValueError, "2",
                  lambda: cd.estimate_relative_motion(np.zeros((40, 3), np.float32), pts, cam))
    tried.rejects("curvature", "NaN camera centre", ValueError, "non-finite",
                  lambda: cd.curvature(np.array([[0, 0, 0], [np.nan, 0, 1], [0, 0, 2]] * 5, np.float64), 2))


def test_files_and_maps(small_map, tmp_path, tried):
    data, path = small_map
    tried.rejects("ChangeDetector.load", "missing map file", RuntimeError, "nope.map",
                  lambda: cd.ChangeDetector.load(str(tmp_path / "nope.map")))
    (tmp_path / "junk.map").write_bytes(b"\0" * 100)
    tried.rejects("ChangeDetector.load", "100 zero bytes", cd.IoError, "magic",
                  lambda: cd.ChangeDetector.load(str(tmp_path / "junk.map")))
    tried.rejects("Sequence.open", "missing folder", cd.IoError, "no such file",
                  lambda: cd.Sequence.open(str(tmp_path / "none")))
    seq = cd.Sequence.open(str(data))
    tried.rejects("Sequence.load_image", "index beyond the sequence", ValueError, "out of range",
                  lambda: seq.load_image(len(seq)))
    det = cd.ChangeDetector.load(str(path))
    tried.rejects("ChangeDetector.save", "path in a missing folder", cd.IoError, "missing",
                  lambda: det.save(str(tmp_path / "missing" / "m.map")))
    assert list(tmp_path.iterdir()) == [tmp_path / "junk.map"]
    tried.ok("ChangeDetector.save", "path in a missing folder", "IoError; nothing written")
    tried.rejects("ChangeDetector.detect", "no map loaded", RuntimeError, "no map",
                  lambda: cd.ChangeDetector().detect(np.zeros((32, 32), np.uint8)))


def test_unreadable_frames_fail_or_skip(small_map, tmp_path, tried):
    data, _ = small_map
    seq_dir = tmp_path / "seq"
    (seq_dir / "images").mkdir(parents=True)
    src = sorted((data / "images").iterdir())[:16]
    for f in src:
        (seq_dir / "images" / f.name).write_bytes(f.read_bytes())
    (seq_dir / "calib.txt").write_text((data / "calib.txt").read_text())
    broken = seq_dir / "images" / src[7].name
    broken.write_bytes(b"not an image")
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size = 200
    opt.motion_prior.rounds = 1
    opt.motion_prior.words = 20
    opt.bolcf.vocabulary.words = 32
    tried.rejects("ChangeDetector.build_map", "a corrupt image (default FAIL)", cd.IoError, src[7].name,
                  lambda: cd.ChangeDetector(opt).build_map(cd.Sequence.open(str(seq_dir))))
    opt.unreadable_frames = cd.UnreadableFrames.SKIP
    det = cd.ChangeDetector(opt)
    stats = det.build_map(cd.Sequence.open(str(seq_dir)))
    assert stats.frames == 15 and len(det) == 15
    assert [s.index for s in stats.skipped_frames] == [7]
    assert src[7].name in stats.skipped_frames[0].path and "decode" in stats.skipped_frames[0].error
    tried.ok("ChangeDetector.build_map", "a corrupt image (UnreadableFrames.SKIP)",
             "built from the 15 readable frames; stats.skipped_frames names it")
