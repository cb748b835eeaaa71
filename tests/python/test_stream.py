"""The online detector from Python, as a robot app or a notebook uses it: frames pushed one at
a time, a generator over a sequence, the filter on its own, and `changedet detect --stream`."""
import json
import subprocess

import numpy as np
import pytest

import changedet as cd


@pytest.fixture(scope="module")
def street(small_map):
    data, path = small_map
    return data, cd.ChangeDetector.load(str(path)), cd.Sequence.open(str(data))


def test_push_one_frame_at_a_time(street):
    data, det, seq = street
    s = cd.DetectionStream(det)
    frames = []
    for i in range(20, 32):
        # Time stamps in the map's time base: a sequence folder without times counts frames.
        f = s.push(seq.load_image(i), float(i))
        frames.append(f)
        assert f.index == i - 20
        assert 0.0 <= f.confidence <= 1.0
        assert f.localization and f.localization[0].weight >= f.localization[-1].weight
        assert isinstance(f.regions, list) and f.features  # changes scored on every frame
        assert {"localize", "odometry", "filter", "detect", "total"} <= set(f.ms)
    # The map's own frames (this test map has a 64-word vocabulary: single frames often miss):
    # the stream is right to a few frames at least as often as single frames.
    right = sum(abs(f.best_frame - i) <= 3 for i, f in zip(range(20, 32), frames))
    right_single = sum(abs(f.observation[0].frame - i) <= 3 for i, f in zip(range(20, 32), frames))
    assert right >= right_single and right >= 6
    assert s.frames == 12
    assert len(s.filter) == len(det) and abs(sum(s.filter.posterior) - 1) < 1e-9
    assert s.map_speed > 0
    s.reset()
    assert s.frames == 0 and s.push(seq.load_image(5)).index == 0


def test_bad_frames_raise_and_leave_the_stream_as_it_was(street):
    data, det, seq = street
    o = cd.StreamOptions()
    o.detect_changes = False
    s = cd.DetectionStream(det, o)
    for i in range(5):
        s.push(seq.load_image(i), float(i))
    before = list(s.filter.posterior)
    with pytest.raises(ValueError, match="before the previous one"):
        s.push(seq.load_image(5), 1.0)
    with pytest.raises(ValueError, match="the stream's frames are 320x240"):
        s.push(np.zeros((120, 160, 3), np.uint8), 6.0)
    with pytest.raises(ValueError):
        s.push(np.zeros((240, 320), np.float32), 6.0)
    assert s.frames == 5 and list(s.filter.posterior) == before
    assert s.push(seq.load_image(5), 5.0).index == 5
    bad = cd.StreamOptions()
    bad.references = "posterior"
    assert bad.references == "posterior"
    with pytest.raises(ValueError, match="checked, posterior, single"):
        bad.references = "best"
    bad.observation_top_k = 0
    with pytest.raises(ValueError, match="observation_top_k"):
        cd.DetectionStream(det, bad)


def test_stream_generator_over_a_sequence_a_path_and_a_list(street):
    data, det, seq = street
    o = cd.StreamOptions()
    o.detect_changes = False
    calls = []
    frames = list(det.stream(seq, o, progress=lambda stage, done, total: calls.append((stage, done, total))))
    assert [f.index for f in frames] == list(range(len(seq)))
    assert calls[-1] == ("stream", len(seq), len(seq))
    right = sum(abs(f.best_frame - i) <= 3 for i, f in enumerate(frames))
    right_single = sum(abs(f.observation[0].frame - i) <= 3 for i, f in enumerate(frames))
    assert right >= right_single and right >= len(seq) // 2
    assert frames[10].image.shape == (240, 320, 3)  # kept for the overlay
    # A path, and an iterable of (image, timestamp) pairs, work the same way.
    assert [f.index for f in det.stream(str(data), o)][:3] == [0, 1, 2]
    images = [(seq.load_image(i), float(i)) for i in range(30, 36)]
    out = list(det.stream(images, o))
    assert [round(f.timestamp) for f in out] == list(range(30, 36))


def test_map_position_filter_on_a_corridor():
    f = cd.MapPositionFilter([float(i) for i in range(100)])
    assert f.estimate().lost
    for t in range(8):
        if t:
            f.predict(1.0)
        truth = 30 + t
        f.update([(j, 1.0 + 0.01 * abs(j - truth)) for j in range(truth - 10, truth + 10)])
    e = f.estimate()
    assert e.best_frame == 37 and not e.lost and e.confidence > 0.5
    with pytest.raises(ValueError, match="not in the map"):
        f.update([(100, 1.0)])
    assert f.estimate().best_frame == 37
    assert cd.MapPositionFilter.arc_length([cd.Pose(), cd.Pose()]) == [0.0, 0.0]


def test_cli_detect_stream_json_lines(street, cli, tmp_path):
    data, det, seq = street
    out = tmp_path / "stream.jsonl"
    r = subprocess.run([cli, "detect", "--map", det.path, "--stream", str(data), "--json-lines", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["index"] for x in lines] == list(range(len(seq)))
    for x in lines:
        assert {"index", "localization", "confidence", "lost", "features", "regions"} <= set(x)
        assert isinstance(x["lost"], bool) and 0 <= x["confidence"] <= 1
        assert {"frame", "weight"} <= set(x["localization"][0])
    right = sum(abs(x["localization"][0]["frame"] - x["index"]) <= 3 for x in lines)
    assert right >= sum(abs(x["single_frame"][0]["frame"] - x["index"]) <= 3 for x in lines)
    # stdout as the frames come; localization only.
    r = subprocess.run([cli, "detect", "--map", det.path, "--stream", str(data), "--json-lines", "-",
                        "--localize-only"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    first = json.loads(r.stdout.splitlines()[0])
    assert first["features"] == [] and first["index"] == 0
    # Usage errors exit 2; an unreadable frame mid-stream exits 1 with one line, no file left.
    r = subprocess.run([cli, "detect", "--map", det.path, "--stream", str(data)], capture_output=True, text=True)
    assert r.returncode == 2 and "--json-lines" in r.stderr
    r = subprocess.run([cli, "detect", "--map", det.path, "--image", str(data / "images" / "000000.png"),
                        "--json-lines", "-"], capture_output=True, text=True)
    assert r.returncode == 2 and "needs --stream" in r.stderr
    broken = tmp_path / "broken"
    (broken / "images").mkdir(parents=True)
    for i in range(4):
        (broken / "images" / f"{i:06d}.png").write_bytes((data / "images" / f"{i:06d}.png").read_bytes())
    (broken / "images" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n not an image")
    bad_out = tmp_path / "broken.jsonl"
    r = subprocess.run([cli, "detect", "--map", det.path, "--stream", str(broken), "--json-lines", str(bad_out)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "000002.png" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not bad_out.exists()


def test_plot_the_stream_and_its_posterior(street):
    matplotlib = pytest.importorskip("matplotlib", reason="python3-matplotlib draws changedet.plot")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import changedet.plot as cplot
    data, det, seq = street
    o = cd.StreamOptions()
    o.detect_changes = False
    s = cd.DetectionStream(det, o)
    frames = [s.push(seq.load_image(i), float(i)) for i in range(10, 30)]
    ax = cplot.stream(frames, det, truth=range(10, 30))
    assert ax.get_xlabel() == "stream frame" and ax.get_ylim() == (-1, len(det))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"posterior (top frames)", "best", "single frame top-1", "truth"} <= set(labels)
    best = [l for l in ax.get_lines() if l.get_label() == "best"][0]
    assert list(best.get_ydata()) == [f.best_frame for f in frames]
    # the belief over the whole map now, from the stream or from its filter
    ax2 = cplot.posterior(s, det)
    line = ax2.get_lines()[0]
    assert len(line.get_ydata()) == len(det) and abs(sum(line.get_ydata()) - 1) < 1e-6
    assert ax2.get_legend().get_texts()[0].get_text() == f"best: frame {frames[-1].best_frame}"
    assert list(cplot.posterior(s.filter).get_lines()[0].get_ydata()) == list(line.get_ydata())
    plt.close("all")
