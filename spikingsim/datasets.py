"""Public import path ``spikingsim.datasets`` (README); the code lives in :mod:`spikingsim.data.datasets`."""
from spikingsim.data.datasets import *  # noqa: F401,F403
from spikingsim.data.datasets import __all__  # noqa: F401
