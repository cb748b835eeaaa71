"""Progress bars for the long calls.

``build_map``, ``add_frames``, ``evaluate`` and ``sim.simulate`` / ``Simulator.write`` accept
``progress=``: a callable called after every frame or task, ``progress(stage, done, total)``
(``progress(done, total)`` for the simulator). tqdm_callback() makes one that drives a tqdm bar
per stage, in notebooks (tqdm.auto) and terminals alike:

    from changedet.progress import tqdm_callback
    with tqdm_callback() as bar:
        detector.build_map(seq, progress=bar)

Ctrl-C (KeyboardInterrupt) works in these calls with or without a progress callable: the C++
work stops at its next report and the exception reaches Python.
"""
import warnings


class TqdmProgress:
    """A progress callable with one tqdm bar per stage; a new stage closes the previous bar.

    Accepts both progress signatures, (stage, done, total) and (done, total) (then the stage
    is `default_stage`). Keyword arguments go to every tqdm bar (e.g. leave=False, file=...)."""

    def __init__(self, default_stage="simulate", **tqdm_kwargs):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # tqdm.auto warns when ipywidgets is missing
                from tqdm.auto import tqdm
        except ImportError as e:
            raise ImportError("changedet.progress.tqdm_callback needs tqdm: install the Debian package "
                              "python3-tqdm (apt-get install python3-tqdm)") from e
        self._tqdm = tqdm
        self._kwargs = tqdm_kwargs
        self._default_stage = default_stage
        self._stage = None
        self._bar = None
        self.stages = []  #: the stages seen, in order

    def __call__(self, *args):
        if len(args) == 3:
            stage, done, total = args
        elif len(args) == 2:
            (done, total), stage = args, self._default_stage
        else:
            raise TypeError(f"progress: expected (stage, done, total) or (done, total), got {len(args)} arguments")
        if stage != self._stage:
            self.close()
            self._stage = stage
            self.stages.append(stage)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._bar = self._tqdm(total=int(total), desc=str(stage), **self._kwargs)
        bar = self._bar
        if bar.total != total:
            bar.total = int(total)
        if done > bar.n:
            bar.update(int(done) - bar.n)
        elif done < bar.n:  # a stage that starts over
            bar.n = int(done)
            bar.refresh()
        if total and done >= total:
            bar.refresh()

    def close(self):
        """Closes the current bar (done when the next stage starts, or by the with block)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def tqdm_callback(**tqdm_kwargs):
    """A TqdmProgress: pass it as progress= to build_map, add_frames, evaluate or sim.simulate.
    Use it in a with block (or call .close()) so that the last bar is closed."""
    return TqdmProgress(**tqdm_kwargs)


class Recorder:
    """A progress callable that only records the calls (stage, done, total): for tests and for
    checking how often a call reports."""

    def __init__(self):
        self.calls = []

    def __call__(self, *args):
        self.calls.append(args if len(args) == 3 else ("simulate",) + tuple(args))
