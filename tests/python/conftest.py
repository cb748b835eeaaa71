import os
import pathlib

import pytest

SHARED = pathlib.Path(os.environ.get("CHANGEDET_SHARED_DATA_DIR",
                                     pathlib.Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))


@pytest.fixture
def shared_data():
    """Path to ../shared/data; skips the test with a message when it is absent."""
    if not SHARED.is_dir():
        pytest.skip(f"test data not found at {SHARED}")
    return SHARED


@pytest.fixture
def cli():
    """Path to the built `changedet` program."""
    exe = os.environ.get("CHANGEDET_BIN")
    if not exe or not os.path.exists(exe):
        pytest.skip("CHANGEDET_BIN not set (run through ctest)")
    return exe
