"""examples/python/plot_fig_g.py draws Fig. G from a `changedet evaluate` JSON, and refuses
one written without the sweeps."""
import json
import pathlib
import subprocess
import sys

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "examples" / "python" / "plot_fig_g.py"


def test_plot_fig_g_writes_the_figure(tmp_path):
    ev = {"tasks": 3, "boxes": 7,
          "iair_vs_r": [{"R": 1, "iair": 10.0}, {"R": 10, "iair": 8.0}],
          "iair_vs_bits": [{"B": 32, "iair": 9.0, "iair_without_motion_prior": 11.0},
                           {"B": 128, "iair": 8.0, "iair_without_motion_prior": 9.5}],
          "prior_effect_vs_keyframe_step": [
              {"step": 1, "better_share": 2 / 3, "better": 2, "worse": 1, "equal": 0},
              {"step": 10, "better_share": 1 / 3, "better": 1, "worse": 1, "equal": 1}]}
    j = tmp_path / "ev.json"
    j.write_text(json.dumps(ev))
    png = tmp_path / "fig.png"
    r = subprocess.run([sys.executable, str(SCRIPT), str(j), str(png)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000

    del ev["iair_vs_bits"]
    j.write_text(json.dumps(ev))
    r = subprocess.run([sys.executable, str(SCRIPT), str(j), str(tmp_path / "no.png")], capture_output=True,
                       text=True)
    assert r.returncode != 0 and "iair_vs_bits" in r.stderr
    assert not (tmp_path / "no.png").exists()
