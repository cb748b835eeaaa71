"""changedet: change detection under global viewpoint uncertainty.

A robot keeps a view-sequence map (the images it saw along a route). Given one new
image and no GPS, changedet finds where in the map it is and scores every local
feature of the new image for how likely it is a change.
"""
from ._changedet import *  # noqa: F401,F403
from ._changedet import __version__  # noqa: F401
