"""`pip install .` (README): Debian's pip installs the repository into a fresh virtual environment
(made with --system-site-packages, so numpy and OpenCV come from Debian) through setup.py, which
builds the extension with CMake; the installed package imports from the environment, carries its
stubs and py.typed, and works. The CMake tree of this test run is reused
(CHANGEDET_CMAKE_BUILD_DIR), so the build step only checks that it is up to date."""
import os
import pathlib
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_pip_install_into_a_venv(tmp_path):
    build = os.environ.get("CHANGEDET_BUILD_DIR")
    if not build or not (pathlib.Path(build) / "CMakeCache.txt").exists():
        pytest.skip("CHANGEDET_BUILD_DIR not set (run through ctest)")
    venv = tmp_path / "venv"
    subprocess.run(["/usr/bin/python3", "-m", "venv", "--system-site-packages", str(venv)], check=True)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["CHANGEDET_CMAKE_BUILD_DIR"] = build
    t0 = time.time()
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-build-isolation", "--no-deps", "--no-index", str(ROOT)],
                       env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    print(f"pip install: {time.time() - t0:.1f} s")
    check = """
import pathlib, sys
import numpy as np
import changedet as cd
pkg = pathlib.Path(cd.__file__).parent
assert str(pkg).startswith(sys.prefix), (pkg, sys.prefix)
for f in ("py.typed", "_changedet.pyi", "__init__.py"):
    assert (pkg / f).exists(), f
k = cd.CameraIntrinsics(500, 500, 320, 240)
print(cd.__version__, k.fx)
"""
    r = subprocess.run([str(py), "-c", check], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    import changedet
    assert r.stdout.split()[0] == changedet.__version__
    assert float(r.stdout.split()[1]) == 500
    r = subprocess.run([str(py), "-m", "pip", "show", "changedet"], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and f"Version: {changedet.__version__}" in r.stdout
