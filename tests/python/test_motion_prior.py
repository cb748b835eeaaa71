"""The motion prior as a notebook user calls it: learn a vocabulary, test motions, save it."""
import numpy as np
import pytest

import changedet as cd


def forward_tracks(n=1500, frames=15, width=320, height=240, seed=0):
    """Tracks of static points seen by a camera driving forward (points flow outwards)."""
    rng = np.random.default_rng(seed)
    cx, cy = width / 2, height / 2
    tracks = []
    for i in range(n):
        x, y, z = rng.uniform(0, width), rng.uniform(0, height), rng.uniform(20, 40)
        zz = z - 0.5 * np.arange(frames)
        t = cd.Track()
        t.id = i
        t.start_frame = i % 20
        t.points = np.stack([cx + (x - cx) * z / zz, cy + (y - cy) * z / zz], axis=1).astype(np.float32)
        tracks.append(t)
    return tracks


def test_options_defaults_and_checks():
    o = cd.MotionPriorOptions()
    assert (o.database_size, o.rounds, o.words, o.tm, o.reference_width, o.unit_offset) == (10000, 100, 1000, 0.0,
                                                                                              1024, 10)
    assert o.tm_false_alarm == 0.05 and o.all_offsets and o.calibration_features == 20000
    with pytest.raises(ValueError, match="tm_false_alarm"):
        cd.MotionPriorOptions(tm_false_alarm=1.5)
    assert cd.MotionPriorOptions(rounds=7).rounds == 7
    with pytest.raises(ValueError, match="rounds"):
        cd.MotionPriorOptions(rounds=0)
    with pytest.raises(ValueError, match="unknown field 'round'"):
        cd.MotionPriorOptions(round=3)


def test_learn_test_save_load(tmp_path):
    # SPEC.md's settings: one 10-frame piece per start frame, Tm = 10 px.
    learner = cd.MotionPriorLearner(cd.MotionPriorOptions(rounds=20, words=1000, tm=10, all_offsets=False))
    anomaly = [False] * 40
    anomaly[30] = True
    learner.add_tracks(forward_tracks(), anomaly, image_width=320)
    s = learner.stats
    assert s.tracks == 1500 and s.features_seen == 1500 * 5 * 2
    assert s.features_skipped_anomaly > 0
    assert s.features_stored == s.features_seen - s.features_skipped_anomaly
    assert learner.features.shape == (s.features_stored, 4)
    vocab = learner.learn()
    s = learner.stats
    assert len(vocab) == s.words == 1000 and s.rounds == 20 and sum(s.pass_histogram) == s.features_stored
    assert vocab.words.shape == (1000, 4) and vocab.words.dtype == np.float32
    assert vocab.threshold_px(320) == pytest.approx(10 * 320 / 1024)

    # A word itself is at distance 0; one moved 30 px across the flow is far.
    w = vocab.words[0]
    assert vocab.nearest_distance(w, 320) == pytest.approx(0.0, abs=1e-4)
    assert not vocab.is_anomalous(*w, 320)
    far = w + np.array([0, 0, 30, -30], np.float32)
    d = vocab.nearest_distance(np.stack([w, far]), 320)
    assert d.shape == (2,) and d[1] > d[0]
    assert list(vocab.anomalous(np.stack([w, far]), 320)) == [False, d[1] > vocab.threshold_px(320)]
    idx, dist = vocab.nearest_word(w, 320)
    assert dist == pytest.approx(0.0, abs=1e-4) and np.allclose(vocab.words[idx], w)

    # Into a map file and back.
    mw = cd.MapFileWriter()
    vocab.save(mw)
    assert cd.MotionVocabulary.SECTION in mw.section_names()
    path = str(tmp_path / "m.map")
    mw.write(path)
    back = cd.MotionVocabulary.load(cd.MapFileReader(path))
    assert np.array_equal(back.words, vocab.words) and back.image_width == 320 and back.tm == 10.0

    # The default calibrates Tm on held-out motions: few fresh static motions are anomalous.
    cal = cd.MotionPriorLearner(cd.MotionPriorOptions(rounds=20))
    cal.add_tracks(forward_tracks(), anomaly, image_width=320)
    cvocab = cal.learn()
    cs = cal.stats
    assert cs.tm_calibrated and cs.calibration_features > 0 and cvocab.tm == pytest.approx(cs.tm)
    assert cs.calibration_q50 <= cs.tm <= cs.calibration_q99 and cs.tm == pytest.approx(cs.calibration_q95)
    held = cal.features[::7][:2000]  # stored motions, words or not: at most ~5 % beyond Tm
    assert vocab.anomalous(held, 320).mean() > cvocab.anomalous(held, 320).mean()
    assert cvocab.anomalous(held, 320).mean() < 0.08

    # Corrupt bytes raise IoError (a RuntimeError), naming the context.
    b = vocab.to_bytes()
    with pytest.raises(cd.IoError, match="ctx"):
        cd.MotionVocabulary.from_bytes(b[:30], "ctx")
    with pytest.raises(RuntimeError, match="trailing"):
        cd.MotionVocabulary.from_bytes(b + b"\0", "ctx")
    empty = cd.MapFileWriter()
    empty.add_section("other", b"x")
    empty.write(str(tmp_path / "e.map"))
    with pytest.raises(cd.IoError, match="motion_prior.vocabulary"):
        cd.MotionVocabulary.load(cd.MapFileReader(str(tmp_path / "e.map")))


def test_bad_input_raises_value_error():
    learner = cd.MotionPriorLearner()
    with pytest.raises(ValueError, match="image_width"):
        learner.add_tracks(forward_tracks(5), None, image_width=0)
    with pytest.raises(ValueError, match="anomaly flags"):
        learner.add_tracks(forward_tracks(5), [False] * 3, image_width=320)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        learner.add_features(np.zeros((3, 3)), 320)
    with pytest.raises(RuntimeError, match="at least 2"):
        learner.learn()
    v = cd.MotionVocabulary(np.zeros((1, 4), np.float32), 640)
    with pytest.raises(ValueError, match="not finite"):
        v.nearest_distance(np.array([np.nan, 0, 0, 0]), 640)
    with pytest.raises(ValueError, match="image_width"):
        cd.MotionVocabulary(np.zeros((1, 4), np.float32), 0)


def test_clustering_rejects_outliers_next_to_clusters():
    rng = np.random.default_rng(4)
    centres = rng.uniform(100, 700, (10, 4))
    lab = rng.integers(0, 10, 19000)
    inliers = centres[lab] + rng.normal(0, 2.0, (19000, 4))
    d = rng.normal(size=(1000, 4))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    outliers = centres[rng.integers(0, 10, 1000)] + d * rng.uniform(8, 16, (1000, 1))
    x = np.vstack([inliers, outliers]).astype(np.float32)
    words, passes, stats = cd.cluster_motion_features(x, cd.MotionPriorOptions(rounds=30))
    assert len(words) == 1000 and passes.shape == (20000,) and stats.rounds == 30
    assert np.all(np.diff(passes[words]) <= 0)
    assert np.mean(words >= 19000) < 0.025  # random selection: 5 %
    assert len(np.unique(lab[words[words < 19000]])) == 10


def test_kitti_learn_and_test(shared_data):
    seq2 = cd.Sequence.open(str(shared_data / "kitti-vo-mini" / "KITTI_sequence_2"))
    vo = cd.VisualOdometry(seq2.intrinsics())
    frames = vo.run(seq2)
    learner = cd.MotionPriorLearner(cd.MotionPriorOptions(unit_offset=2))
    width = seq2.load_image(0, gray=True).shape[1]
    learner.add_tracks(vo.tracker.tracks, [f.anomaly for f in frames], image_width=width)
    vocab = learner.learn()
    assert len(vocab) == 1000 and vocab.image_width == 1241
    assert learner.stats.features_skipped_anomaly > 0
    # The vocabulary explains its own training motions better than shuffled ones.
    f = learner.features[:2000]
    wrong = f.copy()
    wrong[:, 2:] = f[np.random.default_rng(0).permutation(len(f)), 2:]
    assert np.median(vocab.nearest_distance(f, width)) < 0.5 * np.median(vocab.nearest_distance(wrong, width))
