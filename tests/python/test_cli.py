"""The `changedet` program's contract (INTERFACES.md): exit codes, --help, JSON."""
import json
import os
import subprocess

import changedet as cd


def run(cli, *args):
    return subprocess.run([cli, *args], capture_output=True, text=True)


def test_version_and_help(cli):
    r = run(cli, "--version")
    assert r.returncode == 0 and cd.__version__ in r.stdout
    r = run(cli, "--help")
    assert r.returncode == 0 and "map info" in r.stdout
    for sub in [line.split()[0:2] for line in r.stdout.splitlines() if line.startswith("  ")]:
        name = sub if sub[0] in ("map", "vocab") else sub[:1]
        h = run(cli, *name, "--help")
        assert h.returncode == 0 and "usage: changedet" in h.stdout, name


def test_bad_usage_exits_2(cli):
    assert run(cli).returncode == 2
    r = run(cli, "no-such-command")
    assert r.returncode == 2 and "unknown subcommand" in r.stderr
    r = run(cli, "map", "info")
    assert r.returncode == 2
    r = run(cli, "map", "info", "x.map", "--bogus")
    assert r.returncode == 2 and "--bogus" in r.stderr


def test_map_info_json(cli, tmp_path):
    w = cd.MapFileWriter()
    w.add_section("meta", json.dumps({"frames": 12, "keyframes": 2, "parameters": {"R": 10}}).encode())
    w.add_section("blob", b"x" * 100)
    path = str(tmp_path / "m.map")
    w.write(path)
    r = run(cli, "map", "info", path, "--json", "-")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    for key in ("frames", "keyframes", "motion_words", "vocabulary_words", "sections", "parameters"):
        assert key in j
    assert j["frames"] == 12 and j["parameters"]["R"] == 10
    assert {"name": "blob", "bytes": 100} in j["sections"]
    # No vocabulary in this map: nothing referenced outside it.
    assert j["bytes"] == os.path.getsize(path) and j["vocabulary_bytes"] == 0 and j["vocabulary"]["stored"] == "none"
    assert j["background_model"] is False  # no image_difference.background section
    w.add_section("image_difference.background", b"\0" * 8)
    w.write(path)
    assert json.loads(run(cli, "map", "info", path, "--json", "-").stdout)["background_model"] is True


def test_map_info_runtime_error_exits_1_with_one_line(cli, tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_bytes(b"not a map at all, just some bytes that are long enough to pass the size check")
    r = run(cli, "map", "info", str(bad))
    assert r.returncode == 1
    assert len(r.stderr.strip().splitlines()) == 1 and "bad.map" in r.stderr


def test_pipeline_end_to_end(cli, tmp_path):
    """simulate -> map build -> map info -> localize -> detect -> evaluate, as a user runs it."""
    data = tmp_path / "town"
    r = run(cli, "simulate", "--out", str(data), "--frames", "450", "--size", "320x240", "--fps", "5",
            "--exclusion", "60", "--task-step", "10", "--seed", "3")
    assert r.returncode == 0, r.stderr
    tasks = json.loads((data / "tasks.json").read_text())
    assert tasks["exclusion"] == 60 and tasks["tasks"]
    cfg = tmp_path / "small.yaml"
    cfg.write_text("%YAML:1.0\n---\nN: 2000\nrounds: 10\nwords: 200\nvocab: 2048\n")
    m = tmp_path / "town.map"
    r = run(cli, "map", "build", "--sequence", str(data), "--out", str(m), "--config", str(cfg))
    assert r.returncode == 0, r.stderr
    assert "trained on the map" in r.stderr

    info = json.loads(run(cli, "map", "info", str(m), "--json", "-").stdout)
    assert info["frames"] == 450 and info["keyframes"] >= 45
    assert info["motion_words"] > 0 and info["vocabulary_words"] > 0
    assert info["parameters"]["N"] == 2000
    names = {s["name"] for s in info["sections"]}
    assert {"meta", "map.frames", "egomotion.odometry", "motion_prior.vocabulary"} <= names

    t0 = tasks["tasks"][0]
    r = run(cli, "localize", "--map", str(m), "--image", str(data / t0["query"]), "--top", "5", "--json", "-")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)["results"]
    assert len(res) == 5 and res[0]["distance"] <= res[-1]["distance"]

    overlay = tmp_path / "overlay.png"
    r = run(cli, "detect", "--map", str(m), "--tasks", str(data / "tasks.json"), "--task", "0",
            "--json", "-", "--overlay", str(overlay))
    assert r.returncode == 0, r.stderr
    det = json.loads(r.stdout)
    assert det["features"] and {"x", "y", "scale", "likelihood", "reference_frame"} <= set(det["features"][0])
    assert all(abs(f - t0["query_frame"]) > 60 for f in det["references"])
    assert {"localize", "extract", "score"} <= set(det["ms"])
    assert overlay.stat().st_size > 1000
    # Change regions (INTERFACES.md): box in query pixels, score, feature count, best first.
    assert det["scorer"] == "verified"
    for g in det["regions"]:
        x0, y0, x1, y1 = g["box"]
        assert 0 <= x0 < x1 <= 320 and 0 <= y0 < y1 <= 240 and g["features"] >= 1
    assert [g["score"] for g in det["regions"]] == sorted((g["score"] for g in det["regions"]), reverse=True)
    # The paper's scorer on request; an unknown scorer is a usage error.
    r = run(cli, "detect", "--map", str(m), "--tasks", str(data / "tasks.json"), "--task", "0", "--json", "-",
            "--scorer", "paper")
    assert r.returncode == 0, r.stderr
    paper = json.loads(r.stdout)
    assert paper["scorer"] == "paper" and len(paper["features"]) <= len(det["features"])  # no probe points
    r = run(cli, "detect", "--map", str(m), "--tasks", str(data / "tasks.json"), "--task", "0", "--scorer", "best")
    assert r.returncode == 2 and "best" in r.stderr

    # Every scorer on the same localization and points, in one run.
    r = run(cli, "evaluate", "--dataset", str(data), "--map", str(m), "--json", "-", "--max-tasks", "4",
            "--scorers", "paper,paper_noprior,random,flow_difference,median_background")
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    assert [row["name"] for row in ev["scorers"]] == ["verified", "paper", "paper_noprior", "random",
                                                       "flow_difference", "median_background"]
    for key in ("iair_ideal", "auc", "ap30", "ap50", "median_box_rank"):
        assert key in ev
    assert ev["scorers"][0]["iair"] == ev["iair"]
    for row in ev["scorers"][:5]:
        assert {"name", "iair", "median_box_rank", "auc", "ap30", "ap50", "ms"} <= set(row) and row["available"]
    # A moving camera is no static viewpoint: the median background says so instead of a number.
    assert not ev["scorers"][5]["available"] and "static viewpoint" in ev["scorers"][5]["note"]
    r = run(cli, "evaluate", "--dataset", str(data), "--map", str(m), "--scorers", "paper,best")
    assert r.returncode == 2 and "best" in r.stderr

    r = run(cli, "evaluate", "--dataset", str(data), "--map", str(m), "--json", "-", "--sweep-r", "1,5",
            "--sweep-bits", "32,128", "--sweep-keyframe-step", "5,10", "--max-tasks", "6")
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    for key in ("tasks", "boxes", "iair", "iair_without_motion_prior", "motion_prior_better_share",
                "iair_vs_r", "iair_vs_bits", "prior_effect_vs_keyframe_step"):
        assert key in ev
    assert [row["B"] for row in ev["iair_vs_bits"]] == [32, 128]
    assert {"B", "iair", "iair_without_motion_prior"} <= set(ev["iair_vs_bits"][0])
    assert ev["iair_vs_bits"][1]["iair"] == ev["iair_paper"]  # the map's own B
    assert [row["step"] for row in ev["prior_effect_vs_keyframe_step"]] == [5, 10]
    assert {"step", "better_share", "better", "worse", "equal", "iair", "iair_without_motion_prior"} <= set(
        ev["prior_effect_vs_keyframe_step"][0])
    assert ev["prior_effect_vs_keyframe_step"][0]["iair"] == ev["iair_paper"]  # the map's own step (5)
    assert set(ev["localization"]) >= {"top1", "top2", "top5", "top10"}
    assert set(ev["ms_per_query"]) >= {"localize", "extract", "score"}

    # Bad input: exit 1 with one line naming the file, exit 2 for usage.
    r = run(cli, "detect", "--map", str(tmp_path / "nope.map"), "--image", str(data / t0["query"]))
    assert r.returncode == 1 and "nope.map" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run(cli, "detect", "--map", str(m), "--tasks", str(data / "tasks.json"), "--task", "99999")
    assert r.returncode == 2
    r = run(cli, "evaluate", "--dataset", str(data), "--sweep-r", "0,x")
    assert r.returncode == 2
    r = run(cli, "evaluate", "--dataset", str(data), "--map", str(m), "--sweep-bits", "8")
    assert r.returncode == 2 and "--sweep-bits" in r.stderr
    for bad in ("R=0", "Q=1", "B=abc", "R"):
        r = run(cli, "map", "build", "--sequence", str(data), "--out", str(tmp_path / "x.map"), "--set", bad)
        assert r.returncode == 2 and "--set" in r.stderr, bad
    assert not (tmp_path / "x.map").exists()
    # Flags override the file: the map records what was used.
    r = run(cli, "map", "build", "--sequence", str(data), "--out", str(tmp_path / "k.map"), "--config", str(cfg),
            "--set", "keyframe_step=15,B=64")
    assert r.returncode == 0, r.stderr
    info = json.loads(run(cli, "map", "info", str(tmp_path / "k.map"), "--json", "-").stdout)
    assert info["parameters"]["B"] == 64 and info["parameters"]["keyframe_step"] == 15
    assert info["keyframes"] == 30  # 450 frames, every 15th


def test_bench_quick_rows(cli):
    """Every benchmark runs (small sizes) and reports INTERFACES.md's keys."""
    r = run(cli, "bench", "--quick", "--json", "-")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["rows"]
    names = {row["name"] for row in rows}
    assert {"egomotion", "motion_clustering", "bolcf_query", "harris_laplace", "hamming_knn"} <= names
    for row in rows:
        assert {"name", "ms", "baseline", "baseline_ms", "ratio"} <= set(row)
        assert row["ms"] > 0 and row["baseline_ms"] > 0
        assert abs(row["ratio"] - row["baseline_ms"] / row["ms"]) < 1e-6 * max(1.0, row["ratio"])
    assert run(cli, "bench", "--only", "nope").returncode == 2
