"""spikingsim: the SpikingSIM spiking-camera simulator, batched in PyTorch.

>>> import spikingsim, torch
>>> spikes = spikingsim.simulate(torch.rand(8, 1, 28, 28), frames=40, model="spikingsim", seed=0)
>>> spikes.shape   # [B, T, 1, H, W], torch.bool
torch.Size([8, 40, 1, 28, 28])

See README.md for the data path, presets and the command-line tool.
"""
__version__ = "0.1.0"

from spikingsim.camera import Camera, load_camera, preset_names  # noqa: E402
from spikingsim.engine import Simulator, luminance_for_rate, measure_rate_curve, simulate  # noqa: E402

__all__ = ["simulate", "Simulator", "Camera", "load_camera", "preset_names", "measure_rate_curve",
           "luminance_for_rate", "__version__"]
