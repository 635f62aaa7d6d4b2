"""spikingsim: the SpikingSIM spiking-camera simulator, batched in PyTorch.

>>> import spikingsim, torch
>>> spikes = spikingsim.simulate(torch.rand(8, 1, 28, 28), frames=40, model="spikingsim", seed=0)
>>> spikes.shape   # [B, T, 1, H, W], torch.bool
torch.Size([8, 40, 1, 28, 28])

Subpackages follow the data path (docs/design.md):

* :mod:`spikingsim.simulation` -- luminance, Eq. 6 sensor, camera presets, the engine, video, rng
* :mod:`spikingsim.effects` -- the effect library (one file per physical effect)
* :mod:`spikingsim.data` -- on-the-fly transforms, datasets, offline conversion
* :mod:`spikingsim.formats` -- ``.npz`` / ``.dat`` recordings and the HDF5 spike dataset
* :mod:`spikingsim.analysis` -- reconstruction, metrics, the Table II validation
* :mod:`spikingsim.diagnosis` -- the sim-to-real gap diagnosis
* :mod:`spikingsim.cli` -- the ``spikingsim`` command

The names below are imported on first use (PEP 562), so ``import spikingsim`` and
``spikingsim --help`` do not pay for torch until something is simulated.
"""
from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "simulate": "spikingsim.simulation.engine",
    "Simulator": "spikingsim.simulation.engine",
    "measure_rate_curve": "spikingsim.simulation.rate_curve",
    "luminance_for_rate": "spikingsim.simulation.rate_curve",
    "Camera": "spikingsim.simulation.camera",
    "load_camera": "spikingsim.simulation.camera",
    "preset_names": "spikingsim.simulation.camera",
    "read_spikes": "spikingsim.formats.io",
    "write_spikes": "spikingsim.formats.io",
}

__all__ = [*_EXPORTS, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'spikingsim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
