"""Public import path ``spikingsim.transforms`` (README); the code lives in :mod:`spikingsim.data.transforms`."""
from spikingsim.data.transforms import *  # noqa: F401,F403
from spikingsim.data.transforms import __all__  # noqa: F401
