"""The `changedet` program's contract (INTERFACES.md): exit codes, --help, JSON."""
import json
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


def test_map_info_runtime_error_exits_1_with_one_line(cli, tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_bytes(b"not a map at all, just some bytes that are long enough to pass the size check")
    r = run(cli, "map", "info", str(bad))
    assert r.returncode == 1
    assert len(r.stderr.strip().splitlines()) == 1 and "bad.map" in r.stderr
