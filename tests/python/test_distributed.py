"""changedet.distributed as a user with a Dask cluster runs it (issue #18): build maps of four
routes in parallel, open the map set, localize and detect over all shards, detect and evaluate
in batches, survive a killed worker. On a LocalCluster of 2 worker processes."""
import json
import os
import pathlib
import shutil
import signal
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="python3-distributed is not installed (scripts/install-deps.sh)")

import changedet as cd  # noqa: E402
import changedet.distributed as cdd  # noqa: E402
from conftest import _small_map_options  # noqa: E402

# distributed 2022.12 on tornado 6.2 warns from inside LocalCluster; not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:make_current is deprecated:DeprecationWarning")

ROUTES = 4
FRAMES = 36


def small_options():
    """Map options small enough for tests (small_map's, conftest.py)."""
    return _small_map_options()


def map_content(path):
    """A map file's bytes: builds of one route are reproducible to the byte (the map keeps no
    timings)."""
    return pathlib.Path(path).read_bytes()


def timing_free(obj):
    """A result without its stage timings (they differ run to run, nothing else may)."""
    if isinstance(obj, dict):
        return {k: timing_free(v) for k, v in obj.items() if k not in ("ms", "ms_per_query")}
    if isinstance(obj, list):
        return [timing_free(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    """Four simulated routes (different streets: different seeds), a few tasks each."""
    root = tmp_path_factory.mktemp("routes")
    out = []
    for k in range(ROUTES):
        o = cd.sim.Options()
        o.width, o.height = 320, 240
        o.fx = o.fy = 795.0 * 320 / 1024
        o.frames = FRAMES
        o.seed = 101 + k
        o.mode = "pair"
        cd.sim.simulate(str(root / f"route{k}"), options=o)
        out.append(root / f"route{k}")
    return out


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c, distributed.Client(c) as client:
        yield c, client


@pytest.fixture(scope="module")
def built(routes, cluster, tmp_path_factory):
    _, client = cluster
    storage = tmp_path_factory.mktemp("maps")
    options = cdd.BuildOptions(storage=str(storage), detector=small_options(), vocabulary_sample_frames=40)
    mapset = cdd.build_maps(client, routes, options)
    return storage, mapset, options


def queries(routes, count=6):
    """Query images of the routes' tasks (another traversal of each street), as paths."""
    out = []
    for r in routes:
        tasks = json.loads((r / "tasks.json").read_text())["tasks"]
        out += [str(r / t["query"]) for t in tasks[: max(1, count // len(routes))]]
    return out


def test_build_maps_equals_serial_builds_byte_for_byte(routes, built, tmp_path):
    storage, mapset, _ = built
    assert len(mapset) == ROUTES and mapset.skipped == []
    assert (storage / "mapset.json").exists() and (storage / "vocabulary.vocab").exists()
    # The serial way: the same vocabulary file, one ChangeDetector per route.
    shutil.copy(storage / "vocabulary.vocab", tmp_path / "vocabulary.vocab")
    vocabulary = cd.Vocabulary.open_file(str(tmp_path / "vocabulary.vocab"))
    assert vocabulary.hash == mapset.vocabulary["hash"]
    for route, shard in zip(routes, mapset.shards):
        det = cd.ChangeDetector(small_options())
        det.set_vocabulary(vocabulary)
        det.build_map(cd.Sequence.open(str(route)))
        det.save(tmp_path / "serial.map")
        assert map_content(tmp_path / "serial.map") == map_content(storage / shard["map"]), shard["name"]
        assert shard["frames"] == FRAMES and len(shard["bbox"]) == 6


def test_catalogue_reads_back_and_rerun_skips_unchanged(routes, built, cluster):
    storage, mapset, options = built
    _, client = cluster
    again = cd.distributed.MapSet.read(storage / "mapset.json")
    assert again.to_dict() == mapset.to_dict()
    mtimes = {s["name"]: os.stat(storage / s["map"]).st_mtime_ns for s in mapset.shards}
    rerun = cdd.build_maps(client, routes, options)
    assert sorted(rerun.skipped) == sorted(mtimes) and rerun.to_dict() == mapset.to_dict()
    assert {s["name"]: os.stat(storage / s["map"]).st_mtime_ns for s in rerun.shards} == mtimes
    with pytest.raises(ValueError, match="not a map set catalogue"):
        (storage / "bad.json").write_text("{}")
        cdd.MapSet.read(storage / "bad.json")


def test_map_set_localizes_over_all_shards(routes, built):
    _, mapset, _ = built
    for k, route in enumerate(routes):
        image = cdd.read_image(queries([route], 1)[0])
        ranked = mapset.localize(image, top_r=5)
        assert len(ranked) == 5 and ranked[0].distance <= ranked[-1].distance
        assert ranked[0].shard == f"route{k}"  # a query of street k is found in street k's map
        own = mapset.detector(f"route{k}").localize(image, 5)
        assert [(m.frame, m.distance) for m in ranked if m.shard == f"route{k}"] == \
            [(m.frame, m.distance) for m in own][:sum(m.shard == f"route{k}" for m in ranked)]
    assert cdd.cache_info()["shards"] == ROUTES  # each opened once in this process
    with pytest.raises(ValueError, match="top_r"):
        mapset.localize(image, top_r=0)


def test_detect_many_equals_serial_and_caches_shards_per_worker(routes, built, cluster):
    _, mapset, _ = built
    _, client = cluster
    images = queries(routes)
    serial = [mapset.detect(cdd.read_image(p)) for p in images]
    # as `detect --json`: how many reference images the default scorer registered
    assert all(s["scorer"] == "verified" and s["registered_references"] >= 0 for s in serial)
    results = cdd.detect_many(client, mapset, images, batch_size=2)
    assert [r["index"] for r in results] == list(range(len(images)))
    assert [r["image"] for r in results] == images
    for r, s in zip(results, serial):
        assert timing_free({k: v for k, v in r.items() if k not in ("index", "image")}) == timing_free(s)
    # Shards stay open between tasks: every worker opened each shard at most once.
    info = client.run(cdd.cache_info)
    assert all(i["loads"] <= ROUTES and i["hits"] > 0 for i in info.values())
    frame = results.to_dataframe()
    assert list(frame["index"]) == list(range(len(images))) and "shard" in frame
    assert len(results.json_lines().splitlines()) == len(images)


def test_evaluate_many_equals_serial(routes, built, cluster):
    storage, mapset, _ = built
    _, client = cluster
    jobs = [{"dataset": str(r), "map": mapset.map_path(s), "options": {"max_tasks": 3}}
            for r, s in zip(routes[:2], mapset.shards[:2])]
    reports = cdd.evaluate_many(client, jobs)
    for job, rep in zip(jobs, reports):
        o = cd.EvaluationOptions()
        o.max_tasks = 3
        serial = cd.evaluate(cd.ChangeDetector.load(job["map"]), job["dataset"], options=o)
        assert timing_free(rep) == timing_free(dict(serial, dataset=job["dataset"]))
    # Without a map: built on the worker from the dataset, as `changedet evaluate` does.
    vocabulary = str(storage / "vocabulary.vocab")
    job = {"dataset": str(routes[2]), "vocabulary": vocabulary, "detector_options": small_options(),
           "options": {"max_tasks": 2}}
    [rep] = cdd.evaluate_many(client, [job])
    det = cd.ChangeDetector(small_options())
    det.set_vocabulary(cd.Vocabulary.open_file(vocabulary))
    det.build_map(cd.Sequence.open(str(routes[2])))
    o = cd.EvaluationOptions()
    o.max_tasks = 2
    assert timing_free(rep) == timing_free(dict(cd.evaluate(det, str(routes[2]), options=o), dataset=str(routes[2])))
    assert cdd.evaluate_one(job)["tasks"] == rep["tasks"]
    with pytest.raises(ValueError, match="unknown key"):
        cdd.evaluate_many(client, [{"dataset": str(routes[0]), "options": {"max_task": 3}}])


def worker_pids(client):
    return client.run(os.getpid)


def run_killing_a_worker(client, job, delay_s):
    """Runs job() while one worker process is armed to kill itself (SIGKILL) delay_s into the
    first task it runs, if that task is still running then; returns job()'s result."""
    def arm(dask_worker):  # a closure: pickled by value, the workers cannot import this file
        def watch():
            while True:
                if dask_worker.state.executing_count > 0:
                    time.sleep(delay_s)
                    if dask_worker.state.executing_count > 0:
                        os.kill(os.getpid(), signal.SIGKILL)
                time.sleep(0.002)

        threading.Thread(target=watch, daemon=True).start()
        return os.getpid()

    address = sorted(worker_pids(client))[0]
    armed = client.run(arm, workers=[address])[address]
    result = job()
    assert armed not in worker_pids(client).values(), "the armed worker was not killed"
    return result


def test_build_maps_survives_a_killed_worker(routes, built, cluster, tmp_path):
    storage, mapset, options = built
    _, client = cluster
    fresh = cdd.BuildOptions(storage=str(tmp_path / "maps"), detector=small_options(),
                             vocabulary=str(storage / "vocabulary.vocab"))
    # What a worker killed while saving leaves: a temp file beside the map (ChangeDetector.save).
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "route1.map.tmp.999999.1").write_bytes(b"CHGDMAP\0 half")
    result = run_killing_a_worker(client, lambda: cdd.build_maps(client, routes, fresh), delay_s=0.2)
    assert [s["name"] for s in result.shards] == [f"route{k}" for k in range(ROUTES)]
    for s, ref in zip(result.shards, mapset.shards):  # every map complete, equal to the first build's
        assert map_content(tmp_path / "maps" / s["map"]) == map_content(storage / ref["map"])
    # Nothing half-written: only the maps, the vocabulary and the catalogue.
    expected = {s["map"] for s in result.shards} | {"vocabulary.vocab", "mapset.json"}
    assert {p.name for p in (tmp_path / "maps").iterdir()} == expected


def test_detect_many_survives_a_killed_worker(routes, built, cluster):
    _, mapset, _ = built
    _, client = cluster
    images = queries(routes, 8)
    serial = [timing_free(mapset.detect(cdd.read_image(p))) for p in images]
    results = run_killing_a_worker(client, lambda: cdd.detect_many(client, mapset, images, batch_size=1),
                                   delay_s=0.02)
    assert sorted(r["index"] for r in results) == list(range(len(images)))  # each exactly once
    assert [timing_free({k: v for k, v in r.items() if k not in ("index", "image")}) for r in results] == serial


def test_bad_input_is_a_clear_error(routes, built, cluster, tmp_path):
    _, mapset, _ = built
    _, client = cluster
    with pytest.raises(ValueError, match="expected a distributed.Client"):
        cdd.detect_many(None, mapset, [])
    with pytest.raises(ValueError, match="not found"):
        cdd.build_maps(client, [tmp_path / "nowhere"], cdd.BuildOptions(storage=str(tmp_path / "m")))
    with pytest.raises(ValueError, match="segment_overlap"):
        cdd.BuildOptions(storage="x", segment_frames=10, segment_overlap=10).check()
    with pytest.raises(ValueError, match="cannot read the image"):
        cdd.read_image(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="unknown keys"):
        mapset.detect(np.zeros((240, 320, 3), np.uint8), {"exclude": 3})


def test_long_routes_become_overlapping_segments(routes, built, cluster, tmp_path):
    storage, mapset, _ = built
    _, client = cluster
    assert cdd.segment_ranges(36, 24, 8) == [(0, 24), (12, 24)]  # the last one ends at the last frame
    assert cdd.segment_ranges(100, 40, 10) == [(0, 40), (30, 40), (60, 40)]
    assert cdd.segment_ranges(20, 24, 8) == [(0, 20)] and cdd.segment_ranges(20, 0, 8) == [(0, 20)]
    route = tmp_path / "route0"
    shutil.copytree(routes[0], route)
    options = cdd.BuildOptions(storage=str(tmp_path / "maps"), detector=small_options(),
                               vocabulary=str(storage / "vocabulary.vocab"), segment_frames=24, segment_overlap=8)
    segmented = cdd.build_maps(client, [route], options)
    assert [(s["name"], s["route"], s["first_frame"], s["frames"]) for s in segmented.shards] == \
        [("route0.000", "route0", 0, 24), ("route0.001", "route0", 12, 24)]
    whole = mapset.shard("route0")["bbox"]
    for s in segmented.shards:  # a segment's poses lie within its route's box
        assert all(whole[i] - 1e-9 <= s["bbox"][i] and s["bbox"][i + 3] <= whole[i + 3] + 1e-9 for i in range(3))
    # A segment's map is the serial build of its sequence folder (links to the route's frames).
    det = cd.ChangeDetector(small_options())
    det.set_vocabulary(cd.Vocabulary.open_file(str(tmp_path / "maps" / "vocabulary.vocab")))
    det.build_map(cd.Sequence.open(segmented.shards[1]["sequence"]))
    det.save(tmp_path / "serial.map")
    assert map_content(tmp_path / "serial.map") == map_content(tmp_path / "maps" / "route0.001.map")
    # A frame of the second segment only changes: the rerun rebuilds that segment alone.
    images = sorted((route / "images").iterdir())
    shutil.copy(images[30], images[31])
    rerun = cdd.build_maps(client, [route], options)
    assert rerun.skipped == ["route0.000"]
    assert rerun.shards[1]["input_hash"] != segmented.shards[1]["input_hash"]


def test_shards_near_a_position_and_cache_budget(built):
    storage, mapset, _ = built
    box = mapset.shard("route2")["bbox"]
    centre = [(box[i] + box[i + 3]) / 2 for i in range(3)]
    assert "route2" in mapset.shards_near(centre, 1.0)
    assert mapset.shards_near([1e9, 1e9, 1e9], 10.0) == []
    # A budget of one map's bytes keeps one shard open: the next one evicts it.
    small = cdd.MapSet.read(storage / "mapset.json", cache_bytes=max(s["bytes"] for s in mapset.shards))
    before = cdd.cache_info()["evictions"]
    small.detector("route0")
    small.detector("route1")
    info = cdd.cache_info()
    assert info["shards"] == 1 and info["evictions"] >= before + 1


def test_options_travel_as_plain_dicts():
    opt = small_options()
    opt.unreadable_frames = cd.UnreadableFrames.SKIP
    opt.scorer_kind = "paper"
    state = cdd.options_state(opt)
    back = cdd.apply_options_state(cd.ChangeDetectorOptions(), json.loads(json.dumps(state)))
    assert cdd.options_state(back) == state and back.to_dict() == opt.to_dict()
    assert back.motion_prior.database_size == 500 and back.unreadable_frames == cd.UnreadableFrames.SKIP


def run_cli(*args, env=None):
    import subprocess
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, **(env or {})))


def test_cli_hands_map_build_and_evaluate_to_the_scheduler(cli, routes, built, cluster, tmp_path):
    storage, mapset, _ = built
    local, _ = cluster
    address = local.scheduler_address
    config = tmp_path / "small.yaml"
    config.write_text("%YAML:1.0\n---\nN: 500\nrounds: 2\nwords: 50\nvocab: 64\n")  # small_options()
    two = ",".join(str(r) for r in routes[:2])
    out = tmp_path / "maps"
    r = run_cli(cli, "map", "build", "--scheduler", address, "--sequence", two, "--out", out,
                "--vocabulary", storage / "vocabulary.vocab", "--config", config)
    assert r.returncode == 0, r.stderr
    assert "mapset.json: 2 shards" in r.stdout
    for name in ("route0", "route1"):
        assert map_content(out / f"{name}.map") == map_content(storage / f"{name}.map")
    maps = f"{out / 'route0.map'},{out / 'route1.map'}"
    r = run_cli(cli, "evaluate", "--scheduler", address, "--dataset", two, "--map", maps, "--max-tasks", "2",
                "--json-lines", "-")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    o = cd.EvaluationOptions()
    o.max_tasks = 2
    for route, line in zip(routes[:2], lines):
        serial = cd.evaluate(cd.ChangeDetector.load(out / f"{route.name}.map"), str(route), options=o)
        assert timing_free(line) == timing_free(dict(serial, dataset=str(route)))
    # Bad usage: exit 2, one line.
    r = run_cli(cli, "evaluate", "--scheduler", address)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "--dataset" in r.stderr
    # Without the flag nothing changes: the C++ evaluate takes one dataset folder.
    r = run_cli(cli, "evaluate", "--dataset", two, "--map", maps)
    assert r.returncode == 1 and "tasks.json" in r.stderr and len(r.stderr.splitlines()) == 1


def test_cli_without_distributed_fails_with_one_line(cli, tmp_path):
    fake = tmp_path / "fake" / "distributed"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('distributed is not installed here')\n")
    r = run_cli(cli, "evaluate", "--scheduler", "tcp://127.0.0.1:8786", "--dataset", tmp_path,
                env={"PYTHONPATH": str(tmp_path / "fake")})
    assert r.returncode == 1 and len(r.stderr.splitlines()) == 1
    assert "'distributed' is not installed" in r.stderr
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "changedet.distributed"], capture_output=True, text=True)
    assert r.returncode == 2 and "evaluate | map build" in r.stderr


def test_worker_threads_from_the_preload_hook(monkeypatch):
    import cv2
    previous = cdd.set_opencv_threads(1)
    try:
        assert cv2.getNumThreads() == 1
        monkeypatch.setenv("CHANGEDET_OPENCV_THREADS", "2")
        cdd.dask_setup(worker=None)  # what `dask-worker --preload changedet.distributed` calls
        assert cv2.getNumThreads() == 2
        with pytest.raises(ValueError, match="n >= 1"):
            cdd.set_opencv_threads(0)
    finally:
        cdd.set_opencv_threads(previous)
