"""What a notebook user sees (issue #19): reprs, _repr_png_ / _repr_html_, to_dataframe(),
EvaluationReport, and the changedet.plot helpers."""
import io
import json
import os

import numpy as np
import pytest

import changedet as cd
from changedet import display
from changedet.progress import Recorder

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def loaded(small_map):
    data, path = small_map
    return data, cd.ChangeDetector.load(str(path))


@pytest.fixture(scope="module")
def detection(loaded):
    data, det = loaded
    img = cd.Sequence.open(str(data)).load_image(30)
    q = cd.DetectOptions()
    q.exclude_frame, q.exclusion = 30, 3
    return img, det.detect(img, q)


@pytest.fixture(scope="module")
def report(loaded, tmp_path_factory):
    data, det = loaded
    images = sorted((data / "images").iterdir())
    tasks = {"exclusion": 5, "tasks": [
        {"query": f"images/{images[f].name}", "query_frame": f, "changes": [[20, 20, 120, 100]]} for f in (20, 40)]}
    tf = tmp_path_factory.mktemp("tasks") / "tasks.json"
    tf.write_text(json.dumps(tasks))
    eo = cd.EvaluationOptions()
    eo.sweep_r = [1, 5]
    eo.scorers = ["paper", "random"]
    rec = Recorder()
    rep = cd.evaluate(det, str(data), str(tf), eo, progress=rec)
    assert [c for c in rec.calls if c[0] == "evaluate"][-1] == ("evaluate", 2, 2)
    return rep


def decode_png_size(data):
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_png_encoder_round_trips_through_matplotlib():
    import matplotlib.image as mpimg

    rgb = np.zeros((7, 5, 3), np.uint8)
    rgb[2, 3] = (255, 10, 20)
    png = display.png_bytes(rgb)
    assert decode_png_size(png) == (5, 7)
    back = (mpimg.imread(io.BytesIO(png), format="png") * 255).round().astype(np.uint8)
    assert np.array_equal(back[:, :, :3], rgb)
    assert decode_png_size(display.png_bytes(np.full((3, 4), 9, np.uint8))) == (4, 3)
    with pytest.raises(ValueError, match="uint8"):
        display.png_bytes(np.zeros((3, 3), np.float32))


def test_detection_result_displays_as_its_overlay(detection):
    img, r = detection
    assert r.image is img  # detect() keeps a reference to the query image, not a copy
    text = repr(r)
    assert text.startswith("DetectionResult(") and f"{len(r)} features" in text and "references" in text
    png = r._repr_png_()
    assert decode_png_size(png) == (img.shape[1], img.shape[0])
    over = r.overlay()
    assert over.shape == img.shape and over.dtype == np.uint8
    # The result's regions (DetectionResult.regions) are drawn by render_overlay in magenta:
    # the overlay differs from the one without regions exactly where those boxes are.
    assert r.regions, "the fixture's query should have change regions"
    plain = r.overlay(regions=False)
    diff = (over != plain).any(axis=2)
    assert (over[diff] == display.REGION_COLOUR).all(axis=1).any()
    near = np.zeros_like(diff)  # the best five boxes (outlined in black) and their rank labels
    for g in r.regions[:5]:
        x0, y0 = max(0, int(g.box.x0) - 3), max(0, int(g.box.y0) - 3)
        near[y0:int(g.box.y1) + 3, x0:int(g.box.x1) + 3] = True
        near[y0:y0 + 24, x0:x0 + 24] = True  # the label starts inside the box and may run past a small one
    assert (diff & near).sum() > 0.95 * diff.sum()
    assert f"{len(r.regions)} regions" in text and f"scorer {r.scorer}" in text
    # Without its image (a result kept without it) the display falls back to the text repr.
    r.image = None
    try:
        assert r._repr_png_() is None
        with pytest.raises(ValueError, match="no image"):
            r.overlay()
        assert decode_png_size(display.png_bytes(r.overlay(img))) == (img.shape[1], img.shape[0])
    finally:
        r.image = img


def test_detection_dataframe_columns(detection):
    pd = pytest.importorskip("pandas")
    _, r = detection
    df = r.to_dataframe()
    assert list(df.columns) == ["x", "y", "scale", "likelihood", "reference_frame", "false_alarm"]
    assert len(df) == len(r)
    assert np.allclose(df["likelihood"], r.likelihood) and np.array_equal(df["reference_frame"], r.reference_frame)
    assert isinstance(df, pd.DataFrame)
    regions = r.regions_dataframe()
    assert list(regions.columns) == ["x0", "y0", "x1", "y1", "score", "features", "false_alarm"]
    assert len(regions) == len(r.regions) > 0
    assert np.allclose(regions[["x0", "y0", "x1", "y1"]].to_numpy(), r.boxes)
    assert np.allclose(regions["score"], r.region_scores)
    assert list(regions["features"]) == [g.features for g in r.regions]


def test_without_pandas_the_error_names_the_package(detection, report, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pandas(name, *a, **k):
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError("No module named 'pandas'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(ImportError, match="python3-pandas"):
        detection[1].to_dataframe()
    with pytest.raises(ImportError, match="python3-pandas"):
        report.to_dataframe()


def test_detector_repr_and_summary_card(loaded, small_map):
    _, det = loaded
    text = repr(det)
    assert text.startswith("ChangeDetector(") and f"{len(det)} frames" in text
    assert f"{det.vocabulary_words} vocabulary words" in text and 0 < det.vocabulary_words <= 64
    assert det.motion_words > 0 and tuple(det.image_size) == (320, 240)
    card = det._repr_html_()
    for needle in ("frames", "keyframes", "vocabulary words", "motion words", "bytes", "parameters",
                   f"{os.path.getsize(small_map[1]):,}", "bolcf.index"):
        assert needle in card, needle
    s = det.summary()
    assert s["keyframes"] == len(det.keyframes()) and s["bytes"] == os.path.getsize(small_map[1])
    assert "B" in s["parameters"]
    empty = cd.ChangeDetector()
    assert repr(empty) == "ChangeDetector(no map)" and "no map" in empty._repr_html_()


def test_reprs_of_options_stats_and_sequences(small_map):
    data, _ = small_map
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size, opt.motion_prior.rounds, opt.motion_prior.words = 500, 2, 50
    opt.bolcf.vocabulary.words = 64
    det = cd.ChangeDetector(opt)
    stats = det.build_map(cd.Sequence.open(str(data)))
    assert det.build_stats is stats and det.path is None
    assert repr(stats).startswith("MapBuildStats(frames=60, keyframes=12, ") and repr(stats).endswith(" s)")
    assert "anomaly ego-motion frames" in det._repr_html_() and "not saved yet" in det._repr_html_()
    o = cd.ChangeDetectorOptions()
    assert repr(o).startswith("ChangeDetectorOptions(") and "B=128" in repr(o)
    d = repr(cd.DetectOptions())
    assert d.startswith("DetectOptions(") and "top_r=" in d and "use_motion_prior=True" in d
    assert "sweep_r=[]" in repr(cd.EvaluationOptions())
    assert repr(cd.sim.Options()).startswith("Options(") and "width=1024" in repr(cd.sim.Options())
    s = cd.Sequence.open(str(data))
    assert repr(s) == f"Sequence(kind={s.kind!r}, path={s.path!r}, 60 frames, poses, fx={s.intrinsics().fx:.1f})"


def test_evaluation_report_is_the_json_dict_with_a_table(report, tmp_path):
    assert isinstance(report, dict) and isinstance(report, cd.EvaluationReport)
    assert report["tasks"] == 2 and "iair" in report and [r["R"] for r in report["iair_vs_r"]] == [1, 5]
    text = repr(report)
    assert text.startswith("EvaluationReport(tasks=2") and "iair=" in text and "sweeps: iair_vs_r" in text
    assert f"scorer={report['scorer']}" in text and "iair_paper=" in text
    page = report._repr_html_()
    assert page.startswith("<div>") and "<table" in page and "localization top1" in page and "iair_vs_r" in page
    assert "<summary>scorers</summary>" in page and "iair_over_ideal" in page and "iair_ideal" in page
    report.write(tmp_path / "ev.json")
    back = cd.EvaluationReport.read(tmp_path / "ev.json")
    assert back == report and json.loads((tmp_path / "ev.json").read_text())["tasks"] == 2


def test_evaluation_report_dataframes(report):
    pytest.importorskip("pandas")
    df = report.to_dataframe()
    assert list(df.columns) == ["query", "query_frame", "iair", "iair_paper", "iair_without_motion_prior",
                                "regions", "top1_correct", "top1_error_m", "features"]
    assert list(df["query_frame"]) == [20, 40]
    assert list(report.sweep_dataframe("iair_vs_r")["R"]) == [1, 5]
    # The real `scorers` table of the evaluate JSON: the detector's scorer first, then the asked ones.
    sc = report.scorers_dataframe()
    assert list(sc.columns[:10]) == ["name", "iair", "iair_ideal", "iair_over_ideal", "median_box_rank", "auc",
                                     "ap30", "ap50", "best_f1", "ms"]
    assert list(sc["name"]) == [report["scorer"], "paper", "random"]
    assert sc["iair"].iloc[0] == pytest.approx(report["iair"])
    assert sc["iair_ideal"].iloc[0] == pytest.approx(report["iair_ideal"])
    assert sc["iair_over_ideal"].iloc[0] == pytest.approx(report["iair"] / report["iair_ideal"])
    with pytest.raises(KeyError, match="scorers"):
        cd.EvaluationReport({"tasks": 0}).scorers_dataframe()


def test_plot_helpers_return_matplotlib_objects(detection, report, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import changedet.plot as cplot

    img, r = detection
    ax = cplot.overlay(r, gt_boxes=[[20, 20, 120, 100]])
    shown = min(5, len(r.regions))
    assert isinstance(ax, matplotlib.axes.Axes) and len(ax.collections) == 1 and len(ax.patches) == 1 + shown
    assert len(cplot.overlay(r, regions=0).patches) == 0
    ax2 = cplot.regions(r, img)
    assert isinstance(ax2, matplotlib.axes.Axes)
    assert len(ax2.patches) == len(r.regions) > 0 and ax2.get_title() == f"{len(r.regions)} change regions"
    x0, y0 = ax2.patches[0].get_xy()
    assert (x0, y0) == pytest.approx((r.regions[0].box.x0, r.regions[0].box.y0))
    assert "no change regions" in cplot.regions(type("NoRegions", (), {})(), img).get_title()
    fig = cplot.fig_g(report)
    assert isinstance(fig, matplotlib.figure.Figure) and len(fig.axes) == 1  # only iair_vs_r was swept
    full = {"tasks": 3, "boxes": 7, "iair_vs_r": [{"R": 1, "iair": 10.0}, {"R": 10, "iair": 8.0}],
            "iair_vs_bits": [{"B": 32, "iair": 9.0, "iair_without_motion_prior": 11.0},
                             {"B": 128, "iair": 8.0, "iair_without_motion_prior": 9.5}],
            "prior_effect_vs_keyframe_step": [{"step": 1, "better": 2, "worse": 1, "equal": 0},
                                              {"step": 10, "better": 1, "worse": 1, "equal": 1}]}
    (tmp_path / "ev.json").write_text(json.dumps(full))
    fig3 = cplot.fig_g(str(tmp_path / "ev.json"))
    assert len(fig3.axes) == 3
    fig3.savefig(tmp_path / "g.png")
    assert (tmp_path / "g.png").read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match="iair_vs_r"):
        cplot.fig_g({"tasks": 1})
    assert isinstance(cplot.localization(r), matplotlib.axes.Axes)
    plt.close("all")


def test_regions_of_other_objects_are_drawn_too(detection):
    """Any object with DetectionResult's attributes and .regions of objects with .box
    ([x0, y0, x1, y1] or a Box), .score and .features (a count or a list) is drawn the same
    way: render_overlay draws only ChangeRegion, the others are drawn in Python."""
    import matplotlib

    matplotlib.use("Agg")
    import changedet.plot as cplot

    img, r = detection

    class Region:
        def __init__(self, box, score, features):
            self.box, self.score, self.features = box, score, features

    class WithRegions:
        def __init__(self, r):
            self._r = r
            self.regions = [Region([10, 10, 60, 50], 0.9, [1, 2, 3]), Region(cd.Box(100, 100, 140, 150), 0.4, [])]

        def __getattr__(self, name):
            return getattr(self._r, name)

        def __len__(self):
            return len(self._r)

    w = WithRegions(r)
    assert [g["features"] for g in display.result_regions(w)] == [3, 0]
    ax = cplot.regions(w, img)
    assert len(ax.patches) == 2 and ax.get_title() == "2 change regions"
    over = display.overlay_image(w, img)
    assert (over[10, 10:60] == display.REGION_COLOUR).all()
    pytest.importorskip("pandas")
    df = display.regions_dataframe(w)
    assert list(df["score"]) == [0.9, 0.4] and list(df["x1"]) == [60.0, 140.0]
