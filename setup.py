"""`pip install --no-build-isolation .`: builds the `changedet` Python package through CMake.

The extension is built by the project's own CMake tree (the same as `scripts/build.sh`), then its
Python component is installed into a staging folder and copied into the wheel together with
libchangedet (found beside the extension through its $ORIGIN run path). The CMake tree is
kept between installs, so a second install only rebuilds what changed:
  CHANGEDET_CMAKE_BUILD_DIR  the tree to use (default build-pip/cmake; an existing tree such as
                             build/ is reused as it is configured)
  CHANGEDET_BUILD_JOBS       parallel build jobs (default 2)
"""
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = pathlib.Path(__file__).resolve().parent
WORK = ROOT / "build-pip"


def version():
    m = re.search(r"project\(changedet VERSION ([0-9.]+)", (ROOT / "CMakeLists.txt").read_text())
    return m.group(1)


class CMakeBuild(build_ext):
    def build_extension(self, ext):
        tree = pathlib.Path(os.environ.get("CHANGEDET_CMAKE_BUILD_DIR", WORK / "cmake")).resolve()
        jobs = os.environ.get("CHANGEDET_BUILD_JOBS", "2")
        if not (tree / "CMakeCache.txt").exists():
            subprocess.check_call(["cmake", "-S", str(ROOT), "-B", str(tree), "-DCMAKE_BUILD_TYPE=Release",
                                   f"-DPYTHON_EXECUTABLE={sys.executable}", "-DCHANGEDET_BUILD_TESTS=OFF"])
        subprocess.check_call(["cmake", "--build", str(tree), "-j", jobs, "--target", "_changedet"])
        dest = pathlib.Path(self.get_ext_fullpath(ext.name)).parent
        dest.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=WORK) as stage:
            subprocess.check_call(["cmake", "--install", str(tree), "--prefix", stage, "--component", "python"],
                                  stdout=subprocess.DEVNULL)
            pkg = next(pathlib.Path(stage).glob("**/changedet/__init__.py")).parent
            for f in pkg.iterdir():
                shutil.copy2(f, dest / f.name)
        # libchangedet under its SONAME (what _changedet needs), beside the extension.
        lib = next(tree.glob("libchangedet.so.*.*"), None) or next(tree.glob("libchangedet.so.*"))
        soname = re.search(rb"libchangedet\.so\.[0-9.]+", subprocess.check_output(["objdump", "-p", str(lib)]))
        shutil.copy2(lib, dest / (soname.group(0).decode() if soname else lib.name))


WORK.mkdir(exist_ok=True)
setup(
    version=version(),
    packages=["changedet"],
    package_dir={"changedet": "python/changedet"},
    package_data={"changedet": ["py.typed", "*.pyi"]},
    ext_modules=[Extension("changedet._changedet", sources=[])],
    cmdclass={"build_ext": CMakeBuild},
    options={"build": {"build_base": str(WORK / "setuptools")}, "egg_info": {"egg_base": str(WORK)}},
    zip_safe=False,
)
