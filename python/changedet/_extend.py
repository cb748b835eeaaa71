"""Python-side additions to the compiled classes: printable reprs, notebook display,
DataFrames, and thin wrappers that keep what a display needs (the query image of a
detection, the file of a map, the build statistics).

Everything here is attached to the pybind11 classes by install(), called once from
changedet/__init__.py; nothing imports pandas, matplotlib or tqdm until it is used.
"""
import functools

from . import _changedet as _c
from . import display, report


def _wraps(original):
    """functools.wraps for a pybind11 method: keeps its name and its docstring (signature line
    included, so help() still shows the C++ signature)."""
    return functools.wraps(original, assigned=("__name__", "__qualname__", "__doc__"), updated=())


def _wrap_detector():
    cls = _c.ChangeDetector
    detect, build_map, add_frames, save, load = cls.detect, cls.build_map, cls.add_frames, cls.save, cls.load

    @_wraps(detect)
    def detect_keeping_image(self, image, options=None):
        r = detect(self, image, _c.DetectOptions() if options is None else options)
        # A reference, not a copy: the result's overlay (_repr_png_, changedet.plot) draws on it.
        r.image = image
        return r

    @_wraps(build_map)
    def build_map_keeping_stats(self, sequence, progress=None):
        self.build_stats = None
        self.path = None
        stats = build_map(self, sequence, progress)
        self.build_stats = stats
        return stats

    @_wraps(add_frames)
    def add_frames_keeping_stats(self, sequence, first=0, count=0, progress=None):
        stats = add_frames(self, sequence, first, count, progress)
        self.path = None  # the file no longer describes the map
        return stats

    @_wraps(save)
    def save_keeping_path(self, path):
        save(self, str(path))
        self.path = str(path)

    def load_keeping_path(path, vocabulary=None):
        d = load(str(path), None if vocabulary is None else str(vocabulary))
        d.path = str(path)
        return d

    load_keeping_path.__doc__ = load.__doc__
    cls.detect = detect_keeping_image
    cls.build_map = build_map_keeping_stats
    cls.add_frames = add_frames_keeping_stats
    cls.save = save_keeping_path
    cls.load = staticmethod(load_keeping_path)


def _wrap_evaluate():
    evaluate = _c.evaluate

    @_wraps(evaluate)
    def evaluate_report(detector, dataset, tasks="", options=None, progress=None):
        o = _c.EvaluationOptions() if options is None else options
        return report.EvaluationReport(evaluate(detector, str(dataset), str(tasks), o, progress))

    return evaluate_report


def install():
    """Attaches reprs, display hooks and DataFrames; returns the wrapped evaluate()."""
    _wrap_detector()
    display.install(_c)
    return _wrap_evaluate()
