"""Progress in notebooks and Ctrl-C (issue #19): long calls report after every frame or task
through a progress callable (changedet.progress.tqdm_callback draws tqdm bars), and
KeyboardInterrupt stops the C++ work promptly, leaving no map and no file behind."""
import _thread
import io
import os
import threading
import time

import pytest

import changedet as cd
from changedet.progress import Recorder, tqdm_callback


def repeated_sequence(data, root, copies):
    """A long sequence folder made of `copies` rounds of the small dataset's images (symlinks):
    slow enough to interrupt, with no new rendering."""
    images = sorted((data / "images").iterdir())
    out = root / "images"
    out.mkdir(parents=True)
    k = 0
    for _ in range(copies):
        for f in images:
            os.symlink(f, out / f"{k:06d}{f.suffix}")
            k += 1
    (root / "calib.txt").write_text((data / "calib.txt").read_text())
    return cd.Sequence.open(str(root))


def test_build_map_reports_every_frame_of_each_stage(small_map):
    data, _ = small_map
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size, opt.motion_prior.rounds, opt.motion_prior.words = 500, 2, 50
    opt.bolcf.vocabulary.words = 64
    det = cd.ChangeDetector(opt)
    rec = Recorder()
    stats = det.build_map(cd.Sequence.open(str(data)), progress=rec)
    per_stage = {}
    for stage, done, total in rec.calls:
        per_stage.setdefault(stage, []).append((done, total))
    assert list(per_stage) == ["odometry", "motion prior", "vocabulary features", "vocabulary", "localization index",
                               "keyframe features", "calibration"]
    assert [d for d, _ in per_stage["odometry"]] == list(range(0, 61))
    assert [d for d, _ in per_stage["localization index"]] == list(range(1, 61))
    rounds = per_stage["motion prior"]
    assert [d for d, _ in rounds] == list(range(1, rounds[-1][1] + 1))
    words = [d for d, _ in per_stage["vocabulary"]]
    assert words == sorted(words) and words[-1] == det.vocabulary_words
    assert sorted(d for d, _ in per_stage["keyframe features"]) == list(range(1, stats.keyframes + 1))
    # calibration scores min(keyframes, calibration_keyframes) keyframes, reporting before each and at the end
    count = min(stats.keyframes, opt.calibration_keyframes)
    assert [d for d, _ in per_stage["calibration"]] == list(range(0, count + 1))
    assert stats.frames == 60 and det.has_map()


def test_tqdm_callback_draws_one_bar_per_stage():
    pytest.importorskip("tqdm")
    out = io.StringIO()
    with tqdm_callback(file=out, mininterval=0) as bar:
        for i in range(4):
            bar("odometry", i + 1, 4)
        bar("keyframe features", 1, 2)
        bar(2, 2)  # the simulator's signature
    assert bar.stages == ["odometry", "keyframe features", "simulate"]
    text = out.getvalue()
    assert "odometry" in text and "4/4" in text and "keyframe features" in text and "2/2" in text


def test_simulate_takes_a_progress_callable(tmp_path):
    rec = Recorder()
    st = cd.sim.simulate(str(tmp_path / "s"), frames=6, width=160, height=120, progress=rec)
    assert st.frames == 6 and rec.calls[-1] == ("simulate", 6, 6)


def test_ctrl_c_stops_build_map_within_a_second_and_leaves_no_file(small_map, tmp_path):
    data, _ = small_map
    seq = repeated_sequence(data, tmp_path / "long", 12)  # 720 frames: several seconds of work
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    target = out_dir / "long.map"
    det = cd.ChangeDetector()
    sent = {}

    def interrupt():
        time.sleep(0.5)
        sent["t"] = time.monotonic()
        _thread.interrupt_main()  # what Ctrl-C does: SIGINT handled by the main thread

    t = threading.Thread(target=interrupt)
    start = time.monotonic()
    t.start()
    with pytest.raises(KeyboardInterrupt):
        det.build_map(seq)  # no progress callable: the binding still polls for signals
        det.save(str(target))
        pytest.fail("build_map finished before the interrupt (make the sequence longer)")
    caught = time.monotonic()
    t.join()
    assert "t" in sent and caught >= sent["t"], "the interrupt came from somewhere else"
    print(f"KeyboardInterrupt {caught - sent['t']:.3f} s after interrupt_main (build ran {caught - start:.2f} s)")
    assert caught - sent["t"] < 1.0
    assert not det.has_map()
    assert list(out_dir.iterdir()) == []  # neither the map nor a temp file
    # The interrupted detector builds normally afterwards.
    short = cd.Sequence.open(str(data))
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size, opt.motion_prior.rounds, opt.motion_prior.words = 500, 2, 50
    opt.bolcf.vocabulary.words = 64
    det.set_options(opt)
    det.build_map(short)
    assert det.has_map() and len(det) == 60


@pytest.mark.parametrize("stage", ["motion prior", "vocabulary features", "vocabulary", "localization index",
                                   "keyframe features"])
def test_ctrl_c_in_the_parallel_stages(small_map, tmp_path, stage):
    """The parallel stages report from worker threads too; the main thread's reports see the
    signal and the first exception stops the workers."""
    data, _ = small_map
    seq = repeated_sequence(data, tmp_path / "long", 3)
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size, opt.motion_prior.rounds, opt.motion_prior.words = 500, 2, 50
    opt.bolcf.vocabulary.words = 64
    det = cd.ChangeDetector(opt)
    seen = {"n": 0, "t": None}

    def progress(s, done, total):
        if s == stage and seen["t"] is None and (done >= 3 or done == total):
            seen["t"] = time.monotonic()
            _thread.interrupt_main()
        if seen["t"] is not None:
            seen["n"] += 1

    with pytest.raises(KeyboardInterrupt):
        det.build_map(seq, progress=progress)
    assert seen["t"] is not None and time.monotonic() - seen["t"] < 1.0
    assert not det.has_map()
