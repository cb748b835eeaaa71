"""The tutorial notebooks of examples/notebooks execute clean (issue #19): every cell runs in a
fresh kernel of this interpreter (nbclient + ipykernel, Debian's python3-nbclient and
python3-ipykernel); a cell error fails the test. The stored notebooks have no outputs.

The kernel is this interpreter through a kernel spec written into the test's temp folder, so
neither a user's own `python3` kernel spec nor `ipykernel install` is needed; the kernel
inherits PYTHONPATH (the build's python folder) from ctest."""
import json
import os
import pathlib
import sys
import time

import pytest

from conftest import SHARED

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[2] / "examples" / "notebooks"

nbformat = pytest.importorskip("nbformat", reason="python3-nbformat missing (scripts/install-deps.sh)")
nbclient = pytest.importorskip("nbclient", reason="python3-nbclient missing (scripts/install-deps.sh)")
pytest.importorskip("ipykernel", reason="python3-ipykernel missing (scripts/install-deps.sh)")


def kernel_manager(tmp_path):
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    spec = tmp_path / "kernels" / "changedet-python"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "changedet (this Python)", "language": "python"}))
    ksm = KernelSpecManager(kernel_dirs=[str(tmp_path / "kernels")])
    return KernelManager(kernel_name="changedet-python", kernel_spec_manager=ksm)


def run_notebook(name, tmp_path, env):
    path = NOTEBOOKS / name
    nb = nbformat.read(str(path), as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, \
                f"{name} is stored with outputs (regenerate it: examples/notebooks/make_notebooks.py)"
    # Figures inline (as in Jupyter), whatever MPLBACKEND the caller has.
    env = dict(env, MPLBACKEND="module://matplotlib_inline.backend_inline")
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        client = nbclient.NotebookClient(nb, km=kernel_manager(tmp_path), timeout=120,
                                         resources={"metadata": {"path": str(NOTEBOOKS)}})
        t0 = time.monotonic()
        client.execute()  # raises CellExecutionError on the first failing cell
        seconds = time.monotonic() - t0
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    print(f"{name}: {len(nb.cells)} cells in {seconds:.1f} s")
    return nb


def outputs(nb, kind):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if kind in o.get("data", {})]


def test_quickstart_notebook(tmp_path):
    nb = run_notebook("quickstart.ipynb", tmp_path, {"CHANGEDET_NOTEBOOK_OUT": str(tmp_path / "out")})
    # The overlay (DetectionResult._repr_png_), the summary card and the report table, the plots.
    assert len(outputs(nb, "image/png")) >= 4
    html = "".join(o["data"]["text/html"] for o in outputs(nb, "text/html"))
    assert "<b>ChangeDetector</b>" in html and "<b>EvaluationReport</b>" in html
    assert (tmp_path / "out" / "street.map").is_file() and (tmp_path / "out" / "quickstart_overlay.png").is_file()


def test_kitti_notebook(tmp_path):
    if not (SHARED / "kitti-vo-mini" / "KITTI_sequence_2").is_dir():
        pytest.skip(f"KITTI mini data not found at {SHARED / 'kitti-vo-mini'}: kitti.ipynb not run")
    nb = run_notebook("kitti.ipynb", tmp_path, {"CHANGEDET_SHARED_DATA_DIR": str(SHARED)})
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "anomaly frames:" in text and "median localization error" in text
    assert len(outputs(nb, "image/png")) >= 3
