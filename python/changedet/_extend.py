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


def _frames_of(source):
    """(image, timestamp or None) pairs of a stream source: a Sequence, a path that
    Sequence.open reads (folder, KITTI, Malaga, video), an OpenCV VideoCapture, or any
    iterable of uint8 images (or of (image, timestamp) pairs)."""
    import os
    if isinstance(source, (str, os.PathLike)):
        source = _c.Sequence.open(str(source))
    if isinstance(source, _c.Sequence):
        times = [source.frame(i).timestamp for i in range(len(source))]
        increasing = all(b > a for a, b in zip(times, times[1:]))
        for i in range(len(source)):
            yield source.load_image(i), (times[i] if increasing else None)
        return
    if hasattr(source, "read") and hasattr(source, "isOpened"):  # cv2.VideoCapture
        if not source.isOpened():
            raise ValueError("stream: the VideoCapture is not open")
        while True:
            ok, image = source.read()
            if not ok:
                return
            yield image, None
    for item in source:
        if isinstance(item, tuple) and len(item) == 2:
            yield item[0], item[1]
        else:
            yield item, None


def _add_stream(cls):
    def stream(self, source, options=None, progress=None):
        """The online detector over `source` (a Sequence, a path Sequence.open reads, a
        cv2.VideoCapture, or an iterable of uint8 images or (image, timestamp) pairs): a
        generator of StreamFrame, one per frame, as each frame is done. The stream's state
        lives in the generator (changedet.DetectionStream for push() by hand).
        progress(stage, done, total), when given, is called after every frame ("stream",
        frames done, the sequence's length or 0 when unknown)."""
        s = _c.DetectionStream(self, _c.StreamOptions() if options is None else options)
        total = len(source) if isinstance(source, _c.Sequence) else 0
        for k, (image, timestamp) in enumerate(_frames_of(source)):
            frame = s.push(image, timestamp)
            frame.image = image  # the overlay (display, changedet.plot) draws on it
            if progress is not None:
                progress("stream", k + 1, total)
            yield frame

    cls.stream = stream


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
    _add_stream(_c.ChangeDetector)
    display.install(_c)
    return _wrap_evaluate()
