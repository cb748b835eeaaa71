"""The whole pipeline from Python, as a notebook user runs it: simulate a small loop,
build a map, detect, save/load, evaluate."""
import json
import math

import numpy as np
import pytest

import changedet as cd


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    d = tmp_path_factory.mktemp("loop")
    o = cd.sim.Options()
    o.width, o.height = 320, 240
    o.fx = o.fy = 795.0 * 320 / 1024
    o.fps = 5
    o.exclusion = 60
    o.task_step = 10
    o.seed = 11
    o.image_format = "jpg"
    lap = cd.sim.Simulator(o).route_length
    o.frames = int(math.ceil(1.35 * lap / (o.speed / o.fps)))
    stats = cd.sim.simulate(str(d), options=o)
    assert stats.tasks > 0
    return d


@pytest.fixture(scope="module")
def detector(loop):
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size = 2000
    opt.motion_prior.rounds = 10
    opt.motion_prior.words = 200
    opt.bolcf.vocabulary.words = 2048
    det = cd.ChangeDetector(opt)
    stages = []
    stats = det.build_map(cd.Sequence.open(str(loop)), progress=lambda s, d, t: stages.append(s))
    assert stats.frames == len(det) and stats.keyframes == len(det.keyframes())
    assert stats.vocabulary_trained_on_map and stats.motion_words > 0
    assert "odometry" in stages and "total" in stats.ms
    return det


def first_task(loop):
    tasks = json.loads((loop / "tasks.json").read_text())
    return tasks, tasks["tasks"][0]


def first_query(loop):
    """Task 0's query image and the options that leave its own frames out of the map."""
    tasks, t = first_task(loop)
    img = cd.Sequence.open(str(loop)).load_image(t["query_frame"])
    opts = cd.DetectOptions()
    opts.exclude_frame = t["query_frame"]
    opts.exclusion = tasks["exclusion"]
    return tasks, t, img, opts


def test_detect_scores_every_feature(loop, detector):
    tasks, t, img, opts = first_query(loop)
    r = detector.detect(img, opts)
    assert r.xy.dtype == np.float32 and r.xy.shape == (len(r), 2)
    assert r.likelihood.shape == (len(r),) and np.all(np.isfinite(r.likelihood))
    assert len(r) > 50
    assert 0 < len(r.references) <= 10
    assert all(abs(f - t["query_frame"]) > tasks["exclusion"] for f in r.references)
    assert set(r.reference_frame) <= set(r.references) | {-1}
    assert {"localize", "extract", "score"} <= set(r.ms)
    ranked = detector.localize(img, 5, opts)
    assert len(ranked) == 5 and ranked[0].distance <= ranked[-1].distance


def test_regions_as_a_notebook_user_reads_them(loop, detector):
    _, _, img, opts = first_query(loop)
    r = detector.detect(img, opts)
    assert r.scorer == "verified" and r.image_size == (img.shape[1], img.shape[0])
    # regions, best first: boxes as a numpy array, scores, and the objects behind them
    assert r.boxes.dtype == np.float32 and r.boxes.shape == (len(r.regions), 4)
    assert r.region_scores.shape == (len(r.regions),)
    assert np.all(np.diff(r.region_scores) <= 0)
    for g, box in zip(r.regions, r.boxes):
        # an area of image evidence may hold none of the scored points (features == 0)
        assert g.features == len(g.members)
        assert np.allclose(box, [g.box.x0, g.box.y0, g.box.x1, g.box.y1])
        assert 0 <= box[0] < box[2] <= img.shape[1] and 0 <= box[1] < box[3] <= img.shape[0]
        # every member of a region lies in its box
        assert all(g.box.x0 <= r.xy[i, 0] <= g.box.x1 and g.box.y0 <= r.xy[i, 1] <= g.box.y1 for i in g.members)
    # a calibrated false-alarm rate per feature and region: thresholds that mean the same on
    # every query ("regions that fewer than 1 % of the map's static features would reach")
    assert r.false_alarm.dtype == np.float32 and r.false_alarm.shape == (len(r),)
    assert np.all((r.false_alarm > 0) & (r.false_alarm <= 1))
    for g in r.regions:
        assert g.false_alarm == pytest.approx(min((r.false_alarm[i] for i in g.members), default=1.0))
    confident = [g for g in r.regions if g.false_alarm <= 0.01]
    # away from the region peaks (which carry the region's bonus), a higher score is rarer
    peaks = {max(g.members, key=lambda i: r.likelihood[i]) for g in r.regions if g.members}
    rest = sorted((i for i in range(len(r)) if i not in peaks), key=lambda i: r.likelihood[i])
    assert all(r.false_alarm[a] >= r.false_alarm[b] for a, b in zip(rest, rest[1:]))
    assert all(g.false_alarm <= 0.01 for g in confident)
    cal = detector.calibration
    assert cal.samples >= 100 and cal.false_alarm(-1e9) == 1.0
    # the overlay draws the regions
    plain = cd.render_overlay(img, r.features)
    drawn = cd.render_overlay(img, r.features, regions=r.regions)
    assert drawn.shape == img.shape and (len(r.regions) == 0 or np.any(drawn != plain))
    # the paper's scorer, chosen per query
    opts.scorer = "paper"
    rp = detector.detect(img, opts)
    assert rp.scorer == "paper" and len(rp) <= len(r)
    with pytest.raises(ValueError, match="unknown scorer"):
        opts.scorer = "best"
    # a query from another camera size: results in its own pixels
    big = np.ascontiguousarray(np.repeat(np.repeat(img, 2, axis=0), 2, axis=1))
    rb = detector.detect(big, cd.DetectOptions())
    assert rb.image_size == (2 * img.shape[1], 2 * img.shape[0])
    assert rb.xy[:, 0].max() < big.shape[1] and rb.xy[:, 1].max() < big.shape[0]


def test_a_moved_maps_references_are_left_out_quietly(small_map, small_map_options, tmp_path, capfd):
    """The map names its frames' image files; when they are gone (the map was copied without its
    images) detect still works on the features alone, and says so, without a warning per file."""
    import shutil

    data, _ = small_map
    copy = tmp_path / "street"
    shutil.copytree(data, copy)
    det = cd.ChangeDetector(small_map_options)
    det.build_map(cd.Sequence.open(str(copy)))
    query = cd.Sequence.open(str(copy)).load_image(30)
    with_images = det.detect(query, cd.DetectOptions())
    assert with_images.registration_residual > 0
    (copy / "images").rename(tmp_path / "elsewhere")
    capfd.readouterr()
    moved = det.detect(query, cd.DetectOptions())
    assert moved.registered_references == 0 and moved.registration_residual == -1
    assert len(moved.features) > 0 and moved.references == with_images.references
    assert "imread" not in capfd.readouterr().err


def test_registered_reference_images(loop, detector):
    """A moving camera: the reference keyframes' images (read from the map's frame paths) are
    registered onto the query; the result says how many and how well."""
    _, _, img, opts = first_query(loop)
    r = detector.detect(img, opts)
    assert r.registration_residual > 0
    if r.registration_residual <= detector.options.registered.max_residual:
        assert 1 <= r.registered_references <= detector.options.registered.references
    else:
        assert r.registered_references == 0
    # off: the features alone decide, and nothing is registered
    opt = detector.options
    opt.registered.enabled = False
    detector.set_options(opt)
    try:
        r_off = detector.detect(img, opts)
        assert r_off.registered_references == 0 and r_off.registration_residual == -1
    finally:
        opt.registered.enabled = True
        detector.set_options(opt)
    # the evidence itself, as a map over the query: high where the query differs
    refs = [cd.Sequence.open(str(loop)).load_image(f) for f in r.references[:3]]
    z, residual = cd.registered_evidence(img, refs)
    assert z.dtype == np.float32 and z.shape == img.shape[:2]
    # (the detector decodes the JPEGs to grey directly: a hair different from BGR then grey)
    assert residual == pytest.approx(r.registration_residual, rel=0.01)
    assert abs(float(np.median(z))) < 0.5  # a robust z: the median place is unchanged
    with pytest.raises(ValueError, match="no reference"):
        cd.registered_evidence(img, [])
    bad = cd.RegisteredEvidenceOptions()
    bad.working_width = 4
    with pytest.raises(ValueError, match="working_width"):
        cd.registered_evidence(img, refs, bad)
    bad = cd.RegisteredEvidenceOptions()
    assert bad.peak_extent_threshold == pytest.approx(3.0) and bad.blob_threshold == pytest.approx(4.0)
    bad.peak_extent_threshold = 5.0  # above blob_threshold: no hysteresis
    with pytest.raises(ValueError, match="peak_extent_threshold"):
        cd.registered_evidence(img, refs, bad)
    # a cheaper flow preset: the same kind of map, for less time (docs/scoring.md measures it)
    fast = cd.RegisteredEvidenceOptions()
    assert fast.flow == "medium"
    fast.flow = "fast"
    z_fast, residual_fast = cd.registered_evidence(img, refs, fast)
    assert z_fast.shape == z.shape and residual_fast > 0
    fast.flow = "slow"
    with pytest.raises(ValueError, match="ultrafast, fast or medium"):
        cd.registered_evidence(img, refs, fast)


def test_bad_images_raise_value_error(detector):
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((20, 20), dtype=np.float32))
    with pytest.raises(ValueError):
        detector.detect(np.zeros((0, 20), dtype=np.uint8))
    # A strided (non-contiguous) view is copied, not misread.
    img = np.zeros((480, 640, 3), dtype=np.uint8)[::2, ::2]
    assert len(detector.detect(img)) == 0


def test_save_load_and_evaluate(loop, detector, tmp_path):
    path = str(tmp_path / "loop.map")
    detector.save(path)
    loaded = cd.ChangeDetector.load(path)
    assert len(loaded) == len(detector) and loaded.keyframes() == detector.keyframes()
    assert loaded.options.localization.top_r == 10
    opts = cd.EvaluationOptions()
    opts.sweep_r = [1, 10]
    rep = cd.evaluate(loaded, str(loop), options=opts)
    for key in ("tasks", "boxes", "iair", "iair_without_motion_prior", "motion_prior_better_share",
                "localization", "ms_per_query"):
        assert key in rep
    assert rep["tasks"] > 0 and rep["iair"] > 0
    assert set(rep["localization"]) >= {"top1", "top2", "top5", "top10"}
    assert [row["R"] for row in rep["iair_vs_r"]] == [1, 10]
    with pytest.raises(RuntimeError, match="no map"):
        cd.ChangeDetector().detect(np.zeros((10, 10), dtype=np.uint8))


def test_evaluate_sweeps_bits_and_keyframe_step(loop, detector):
    opts = cd.EvaluationOptions()
    opts.max_tasks = 8
    opts.sweep_bits = [32, 128]
    opts.sweep_keyframe_step = [5, 10]
    assert opts.sweep_bits == [32, 128] and opts.map_sequence == ""
    rep = cd.evaluate(detector, str(loop), options=opts)
    bits = {row["B"]: row for row in rep["iair_vs_bits"]}
    assert set(bits) == {32, 128}
    # The references' features are re-extracted from the images: at the map's own B (128)
    # they reproduce the main result exactly; 32 bits rank differently.
    assert bits[128]["iair"] == rep["iair_paper"]
    assert bits[128]["iair_without_motion_prior"] == rep["iair_without_motion_prior"]
    assert bits[32]["iair_without_motion_prior"] != bits[128]["iair_without_motion_prior"]
    steps = {row["step"]: row for row in rep["prior_effect_vs_keyframe_step"]}
    assert set(steps) == {5, 10}
    for key in ("better_share", "better", "worse", "equal", "iair", "iair_without_motion_prior"):
        assert key in steps[5]
    # The map's keyframes are every 5th frame (changedet's default): step 5 is the main result.
    assert steps[5]["iair"] == rep["iair_paper"]
    assert steps[5]["better"] == rep["motion_prior_effect"]["better"]
    assert steps[5]["references_per_task"] >= steps[10]["references_per_task"]
    assert rep["sweep_features"]["frames_extracted"] > 0
    opts.sweep_bits = [8]
    with pytest.raises(ValueError, match="got 8"):
        cd.evaluate(detector, str(loop), options=opts)


def test_options_from_yaml(tmp_path):
    f = tmp_path / "o.yaml"
    f.write_text("%YAML:1.0\n---\nR: 5\nB: 64\nTm: 12.5\n")
    o = cd.ChangeDetectorOptions.read(str(f))
    assert o.localization.top_r == 5 and o.bits == 64 and o.motion_prior.tm == 12.5
    assert o.to_dict()["B"] == 64
    f.write_text("%YAML:1.0\n---\nRR: 5\n")
    with pytest.raises(RuntimeError, match="RR"):
        cd.ChangeDetectorOptions.read(str(f))
