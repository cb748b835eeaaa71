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


# ---- bad-input tests (docs/reliability.md) -------------------------------------------------

_TRIED = []
_FIXED = []


class Tried:
    """Records what a bad-input test tried, printed at the end of the run as
    "[tried] <entry point> | <input> | <outcome>" lines (and "[fixed] <finding>" for the checks
    of fixed findings) for scripts/reliability_table.py."""

    def ok(self, entry, what, outcome):
        _TRIED.append((entry, what, outcome))

    def fixed(self, finding):
        """The test just checked the fix of a finding (docs/reliability.md)."""
        _FIXED.append(" ".join(finding.split()))

    def rejects(self, entry, what, exc, match, fn):
        """fn() must raise `exc` (or a subclass) with a message matching `match` (re.search)."""
        with pytest.raises(exc, match=match) as info:
            fn()
        message = " ".join(str(info.value).split())
        self.ok(entry, what, f"{info.type.__name__}: {message}")
        return info.value


@pytest.fixture
def tried():
    return Tried()


def pytest_terminal_summary(terminalreporter):
    for entry, what, outcome in _TRIED:
        outcome = outcome.replace("|", " ")
        if len(outcome) > 600:  # scripts/reliability_table.py shortens it after normalising paths
            outcome = outcome[:597] + "..."
        terminalreporter.write_line(f"[tried] {entry} | {what} | {outcome}")
    for finding in _FIXED:
        terminalreporter.write_line(f"[fixed] {finding}")


def _test_tmp():
    d = pathlib.Path(os.environ.get("CHANGEDET_TEST_TMP_DIR", pathlib.Path(__file__).resolve().parents[2] / "build" / "test_tmp"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def _small_map_options():
    """The detector options of small_map's map (a small vocabulary and motion prior)."""
    import changedet as cd

    opt = cd.ChangeDetectorOptions()
    opt.motion_prior.database_size = 500
    opt.motion_prior.rounds = 2
    opt.motion_prior.words = 50
    opt.bolcf.vocabulary.words = 64
    return opt


@pytest.fixture
def small_map_options():
    """small_map's options, for a test that builds a map of its own from the same street."""
    return _small_map_options()


@pytest.fixture(scope="session")
def small_map():
    """(dataset folder, map path): a 60-frame simulated street at 320x240 and its map (small
    vocabulary and motion prior), made once under a file lock in $CHANGEDET_TEST_TMP_DIR/small_map
    and reused by every test process."""
    import fcntl

    import changedet as cd

    root = _test_tmp() / "small_map"
    root.mkdir(exist_ok=True)
    data, path = root / "street", root / "street.map"
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (root / "DONE").exists():
            # A map of an older build (unreadable, or calibrated by another scorer revision) is
            # built again.
            try:
                if cd.ChangeDetector.load(str(path)).stale_calibration_revision != 0:
                    (root / "DONE").unlink()
            except Exception:
                (root / "DONE").unlink()
        if not (root / "DONE").exists():
            o = cd.sim.Options()
            o.width, o.height = 320, 240
            o.fx = o.fy = 795.0 * 320 / 1024
            o.frames = 60
            o.seed = 5
            cd.sim.simulate(str(data), options=o)
            det = cd.ChangeDetector(_small_map_options())
            det.build_map(cd.Sequence.open(str(data)))
            det.save(str(path))
            (root / "DONE").write_text("ok\n")
    return data, path
