"""Public import path ``spikingsim.h5store`` (README); the code lives in :mod:`spikingsim.formats.h5store`."""
from spikingsim.formats.h5store import *  # noqa: F401,F403
from spikingsim.formats.h5store import __all__  # noqa: F401
