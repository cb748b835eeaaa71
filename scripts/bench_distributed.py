#!/usr/bin/python3
"""Throughput of changedet.distributed on this machine (issue #18; figures in docs/scale.md):
map building and batch detection with 1 and 2 Dask worker processes against a plain loop in
the same run, Dask's per-task overhead, map bytes per frame and memory per open shard.

    PYTHONPATH=build/python nice -n 10 /usr/bin/python3 scripts/bench_distributed.py [--routes 4] [--frames 60]
    ... scripts/bench_distributed.py --sequences ../shared/data/kitti-vo-mini/KITTI_sequence_1,...  (real routes;
        the queries are frames of the routes themselves)

Prints a table and, with --json FILE, the figures as JSON. Not a test: nothing is asserted.
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import changedet as cd
import changedet.distributed as cdd


def small_options(args):
    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size = 500
    opt.motion_prior.rounds = 2
    opt.motion_prior.words = 50
    opt.bolcf.vocabulary.words = args.words
    return opt


def simulate_routes(root, args):
    routes = []
    w, h = (int(v) for v in args.size.split("x"))
    for k in range(args.routes):
        o = cd.sim.Options()
        o.width, o.height = w, h
        o.fx = o.fy = 795.0 * w / 1024
        o.frames = args.frames
        o.seed = 500 + k
        o.mode = "pair"
        cd.sim.simulate(str(root / f"route{k}"), options=o)
        routes.append(root / f"route{k}")
    return routes


def query_paths(routes, per_route):
    """The routes' task queries (simulated routes), else per_route frames spread over each route."""
    out = []
    for r in routes:
        if (r / "tasks.json").exists():
            tasks = json.loads((r / "tasks.json").read_text())["tasks"]
            out += [str(r / t["query"]) for t in tasks[:per_route]]
        else:
            seq = cd.Sequence.open(str(r))
            out += [seq.frame(i).image_path for i in range(0, len(seq), max(1, len(seq) // per_route))][:per_route]
    return out


def shard_memory(mapset, image_path):
    """RSS growth (bytes) of a fresh process when it opens one shard, then after one detect
    (the keyframe features it touches are paged in from the memory-mapped file)."""
    code = (
        "import sys, json, changedet as cd, changedet.distributed as cdd\n"
        "def rss(): return int(open('/proc/self/statm').read().split()[1]) * 4096\n"
        "ms = cdd.MapSet.read(sys.argv[1]); img = cdd.read_image(sys.argv[2])\n"
        "cd.Vocabulary.open_file(ms.vocabulary_path()); a = rss()\n"
        "d = ms.detector(ms.shards[0]['name']); b = rss()\n"
        "d.detect(img); c = rss()\n"
        "print(json.dumps({'open': b - a, 'after_detect': c - a}))\n")
    out = subprocess.run([sys.executable, "-c", code, str(pathlib.Path(mapset.root) / cdd.CATALOGUE_NAME), image_path],
                         check=True, capture_output=True, text=True, env=os.environ)
    return json.loads(out.stdout)


def noop(x):
    return x


def timed(fn):
    t = time.perf_counter()
    value = fn()
    return time.perf_counter() - t, value


def cpu_seconds():
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def timed_cpu(fn):
    """(wall s, CPU s of this process) of fn(): CPU time does not depend on what else runs."""
    c = cpu_seconds()
    wall, _ = timed(fn)
    return wall, cpu_seconds() - c


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--routes", type=int, default=4)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--size", default="320x240")
    p.add_argument("--words", type=int, default=256, help="vocabulary words")
    p.add_argument("--queries", type=int, default=6, help="query images per route")
    p.add_argument("--noop-tasks", type=int, default=400)
    p.add_argument("--sequences", help="comma-separated real routes instead of simulated ones")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args()
    from distributed import Client, LocalCluster

    cdd.set_opencv_threads(1)  # the plain loop on one core, like each worker below
    figures = {"routes": args.routes, "frames_per_route": args.frames, "size": args.size, "words": args.words,
               "cpus": os.cpu_count(), "load_average_at_start": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="bench_distributed.") as tmp:
        root = pathlib.Path(tmp)
        if args.sequences:
            routes = [pathlib.Path(r).resolve() for r in args.sequences.split(",")]
            args.routes, figures["routes"], figures["size"] = len(routes), len(routes), "real"
        else:
            routes = simulate_routes(root, args)
        opt = small_options(args)
        images = query_paths(routes, args.queries)

        # Vocabulary (once, on 2 workers), then the serial baseline with it: a plain loop.
        with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, silence_logs=40) as c, Client(c) as client:
            t, first = timed(lambda: cdd.build_maps(client, routes, cdd.BuildOptions(storage=str(root / "maps0"), detector=opt)))
        vocabulary = str(root / "maps0" / cdd.VOCABULARY_NAME)
        figures["first_build_with_vocabulary_training_s"] = t

        def serial_build():
            v = cd.Vocabulary.open_file(vocabulary)
            for r in routes:
                d = cd.ChangeDetector(opt)
                d.set_vocabulary(v)
                d.build_map(cd.Sequence.open(str(r)))
                d.save(str(root / "serial.map"))
        figures["build_plain_loop_s"], figures["build_plain_loop_cpu_s"] = timed_cpu(serial_build)

        mapset = cdd.MapSet.read(root / "maps0" / cdd.CATALOGUE_NAME)

        def serial_detect():
            return [mapset.detect(cdd.read_image(q)) for q in images]
        serial_detect()  # open the shards (the workers' caches are warmed the same way below)
        figures["detect_plain_loop_s"], figures["detect_plain_loop_cpu_s"] = timed_cpu(serial_detect)

        # What a query costs per shard searched (each shard's localize extracts the query's
        # features again) and the stages of one detect.
        image0 = cdd.read_image(images[0])
        one = [mapset.shards[0]["name"]]
        t, _ = timed(lambda: [mapset.localize(image0, 10, shards=one) for _ in range(5)])
        figures["localize_ms_one_shard"] = 1000 * t / 5
        t, _ = timed(lambda: [mapset.localize(image0, 10) for _ in range(5)])
        figures["localize_ms_all_shards"] = 1000 * t / 5
        stages = [mapset.detect(image0)["ms"] for _ in range(3)]
        figures["detect_stage_ms"] = {k: sorted(s[k] for s in stages)[1] for k in stages[0]}

        def noop_loop():
            return [noop(i) for i in range(args.noop_tasks)]
        figures["noop_plain_loop_s"], _ = timed(noop_loop)

        for workers in (1, 2):
            with LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None, silence_logs=40) as c, \
                    Client(c) as client:
                client.run(cdd.set_opencv_threads, 1)  # one core a worker, as the plain loop
                storage = root / f"maps{workers}w"

                def workers_cpu():
                    return sum(client.run(cpu_seconds).values())
                c0 = workers_cpu()
                t, _ = timed(lambda: cdd.build_maps(client, routes, cdd.BuildOptions(
                    storage=str(storage), detector=opt, vocabulary=vocabulary)))
                figures[f"build_{workers}w_s"] = t
                figures[f"build_{workers}w_cores_used"] = (workers_cpu() - c0) / t
                cdd.detect_many(client, mapset, images, batch_size=1)  # warm every worker's shard cache
                c0 = workers_cpu()
                t, _ = timed(lambda: cdd.detect_many(client, mapset, images, batch_size=1))
                figures[f"detect_{workers}w_s"] = t
                figures[f"detect_{workers}w_cores_used"] = (workers_cpu() - c0) / t
                t, _ = timed(lambda: client.gather([client.submit(noop, i, pure=False) for i in range(args.noop_tasks)]))
                figures[f"noop_{workers}w_s"] = t

        frames = sum(s["frames"] for s in first.shards)
        figures["frames_per_route"] = frames / len(first.shards)
        map_bytes = sum(s["bytes"] for s in first.shards)
        figures.update(
            frames=frames, queries=len(images), map_bytes=map_bytes, map_bytes_per_frame=map_bytes / frames,
            vocabulary_bytes=os.path.getsize(vocabulary), shard_memory=shard_memory(first, images[0]))
    f = figures
    f["build_frames_per_s"] = {"plain": frames / f["build_plain_loop_s"], "1w": frames / f["build_1w_s"],
                               "2w": frames / f["build_2w_s"]}
    f["detect_images_per_s"] = {"plain": f["queries"] / f["detect_plain_loop_s"], "1w": f["queries"] / f["detect_1w_s"],
                                "2w": f["queries"] / f["detect_2w_s"]}
    f["cpu_s_per_frame_build"] = f["build_plain_loop_cpu_s"] / frames
    f["cpu_s_per_query_detect"] = f["detect_plain_loop_cpu_s"] / f["queries"]
    f["scaling_2w_over_1w"] = {"build": f["build_1w_s"] / f["build_2w_s"], "detect": f["detect_1w_s"] / f["detect_2w_s"]}
    f["dask_overhead_ms_per_task"] = {
        "noop_1w": 1000 * (f["noop_1w_s"] - f["noop_plain_loop_s"]) / args.noop_tasks,
        "detect_1w": 1000 * (f["detect_1w_s"] - f["detect_plain_loop_s"]) / f["queries"],
        "build_1w": 1000 * (f["build_1w_s"] - f["build_plain_loop_s"]) / args.routes}
    rows = [
        ("map build, frames/s", f["build_frames_per_s"]),
        ("detect, images/s", f["detect_images_per_s"]),
    ]
    print(f"{args.routes} routes x {f['frames_per_route']:.0f} frames at {f['size']}, {f['queries']} queries, {os.cpu_count()} CPUs "
          f"(load {f['load_average_at_start']:.1f} at start)")
    print(f"{'':24} {'plain loop':>11} {'1 worker':>9} {'2 workers':>10} {'2w/1w':>6}")
    for (name, v), key in zip(rows, ("build", "detect")):
        print(f"{name:24} {v['plain']:11.2f} {v['1w']:9.2f} {v['2w']:10.2f} {f['scaling_2w_over_1w'][key]:6.2f}")
    print(f"cores the workers got (their CPU s / wall s): build {f['build_1w_cores_used']:.2f} with 1 worker, "
          f"{f['build_2w_cores_used']:.2f} with 2; detect {f['detect_1w_cores_used']:.2f}, {f['detect_2w_cores_used']:.2f}")
    print(f"CPU per frame built {1000 * f['cpu_s_per_frame_build']:.0f} ms, per query detected "
          f"{1000 * f['cpu_s_per_query_detect']:.0f} ms ({len(first.shards)} shards searched)")
    print(f"localize over 1 shard {f['localize_ms_one_shard']:.1f} ms, over all {len(first.shards)} "
          f"{f['localize_ms_all_shards']:.1f} ms; detect stages (ms) {json.dumps(f['detect_stage_ms'])}")
    o = f["dask_overhead_ms_per_task"]
    print(f"Dask overhead per task (1 worker - plain loop): no-op {o['noop_1w']:.2f} ms, detect {o['detect_1w']:.1f} ms, "
          f"map build {o['build_1w']:.0f} ms")
    print(f"map bytes per frame {f['map_bytes_per_frame']:.0f} (vocabulary {f['vocabulary_bytes']} bytes, shared); "
          f"memory per open shard {f['shard_memory']['open'] / 1e6:.2f} MB, after one detect "
          f"{f['shard_memory']['after_detect'] / 1e6:.2f} MB")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(f, indent=2) + "\n")


if __name__ == "__main__":
    main()
