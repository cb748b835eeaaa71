"""changedet: change detection under global viewpoint uncertainty.

A robot keeps a view-sequence map (the images it saw along a route). Given one new
image and no GPS, changedet finds where in the map it is and scores every local
feature of the new image for how likely it is a change.

In notebooks: results, maps and reports display themselves (``_repr_png_`` /
``_repr_html_``), ``to_dataframe()`` gives pandas tables, ``changedet.progress.tqdm_callback()``
draws progress bars for ``build_map``/``evaluate``/``sim.simulate``, and ``changedet.plot``
draws overlays, regions and the paper's Fig. G with matplotlib.
"""
from ._changedet import *  # noqa: F401,F403
from ._changedet import __version__  # noqa: F401
from . import _extend
from . import plot, progress  # noqa: F401  (neither imports matplotlib or tqdm until used)
from .report import EvaluationReport  # noqa: F401

evaluate = _extend.install()
del _extend
