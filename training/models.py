"""LeNet-5 (32C5-AP2-64C5-AP2-FC256-FC10) over spike tensors, as an ANN and as an SNN.

The paper (Sec. IV-B) trains "a LeNet-5 (model structure: 32C5-AP2-64C5-AP2-FC256-FC10)" on
MNIST converted to spikes and does not say how the spike stream enters the network. Two readings
are offered, with the same layers and therefore the same parameter count (317,066):

- ``ann``: a conventional CNN with ReLU on the TFW ("texture from window") reconstruction, i.e. the
  mean over the T readout frames of the spikes. That mean is the spike rate in spikes/frame of each
  pixel; a fixed ``input_scale`` (the same constant for training and test data, never fitted to a
  test set) maps it to roughly [0, 1]: SpikingSIM gives about 0.5 spikes/frame at G = 1, so 2.0.
  ``input_scale: auto`` (:func:`resolve_input_scale`) sets it to 1 / the training camera's white
  rate, so each model sees its own training data on [0, 1] whatever the camera's exposure; the
  constant then belongs to the model and stays with it when it is tested on another camera.
- ``snn``: the same topology with leaky integrate-and-fire (LIF) neurons after each conv / FC
  layer, run over the T frames (each frame's spikes are the input current of that frame), trained
  with a surrogate gradient (fast sigmoid). The logits are the mean over T of the last layer's
  input current, i.e. the membrane of a non-leaky, non-firing read-out integrator divided by T.

Default for :mod:`training.reproduce`: ``ann``. Why: on this project's 2-core CPU reference machine
the quick configuration must train three models and finish in under ten minutes. The ANN costs
one LeNet pass per sample (about 4 M multiply-adds); the SNN costs T = 40 of them plus the
sequential LIF updates and their stored membranes. Measured on one CPU thread, batch 64, T = 40
(forward + backward + Adam): ANN 2,265 samples/s, SNN 22 samples/s, so the quick config's
3 x 3 epochs x 10,000 digits would take about 70 minutes as SNNs. Both variants see exactly the same
information per pixel for a rate-coded static digit (the ANN sees the rate, the SNN the spikes),
and the question of the experiment -- does the simulator that produced the training spikes make
the classifier transfer to a different camera -- is about the data, not the neuron model. Choose
``variant: snn`` in a config to run the spiking reading (on a GPU).
"""
from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn
import torch.nn.functional as F

__all__ = [
    "INPUT_SHAPE",
    "VARIANTS",
    "LeNet5ANN",
    "LeNet5SNN",
    "build_model",
    "check_spikes",
    "count_parameters",
    "fast_sigmoid_spike",
    "lif_sequence",
    "resolve_input_scale",
    "tfw_rate",
]

#: Spatial input size the 32C5-AP2-64C5-AP2 stack needs to end at 64 x 4 x 4 (MNIST).
INPUT_SHAPE: tuple[int, int] = (28, 28)
#: Model variants accepted by :func:`build_model`.
VARIANTS: tuple[str, ...] = ("ann", "snn")


def check_spikes(spikes: Tensor, name: str = "spikes") -> Tensor:
    """Validate a spike batch ``[B, T, 1, 28, 28]`` and return it as float32.

    Args:
        spikes: ``torch.bool`` spikes, or a floating tensor (e.g. area-resized recordings whose
            values are spike fractions in [0, 1]), shape ``[B, T, 1, 28, 28]``.
        name: argument name used in error messages.

    Returns:
        float32 tensor of the same shape on the same device.

    Raises:
        ValueError: not a tensor, wrong number of dimensions, channel != 1, spatial size not 28 x 28,
            T == 0, an integer/complex dtype other than bool or uint8, or non-finite values.

    Example:
        >>> check_spikes(torch.zeros(2, 40, 1, 28, 28, dtype=torch.bool)).dtype
        torch.float32
    """
    if not isinstance(spikes, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor [B, T, 1, 28, 28], got {type(spikes).__name__}")
    if spikes.ndim != 5 or spikes.shape[2] != 1 or tuple(spikes.shape[3:]) != INPUT_SHAPE:
        raise ValueError(f"{name} must have shape [B, T, 1, 28, 28], got {list(spikes.shape)}")
    if spikes.shape[1] == 0:
        raise ValueError(f"{name} must have at least one frame (T >= 1), got T = 0")
    if spikes.dtype in (torch.bool, torch.uint8):
        return spikes.to(torch.float32)
    if not spikes.is_floating_point():
        raise ValueError(f"{name} must be torch.bool, uint8 or floating, got {spikes.dtype}")
    if not bool(torch.isfinite(spikes).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    return spikes.to(torch.float32)


def tfw_rate(spikes: Tensor) -> Tensor:
    """TFW reconstruction: mean spike count per readout frame over the whole window.

    Args:
        spikes: bool or float ``[B, T, 1, H, W]``.

    Returns:
        float32 ``[B, 1, H, W]`` in spikes/frame (in [0, 1] for binary spikes).

    Example:
        >>> s = torch.zeros(1, 4, 1, 28, 28, dtype=torch.bool); s[0, :2] = True
        >>> float(tfw_rate(s).max())
        0.5
    """
    return spikes.to(torch.float32).mean(dim=1)


class _FastSigmoidSpike(torch.autograd.Function):
    """Heaviside forward, fast-sigmoid surrogate derivative 1 / (1 + k|x|)^2 backward."""

    @staticmethod
    def forward(ctx, x: Tensor, slope: float) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(x)
        ctx.slope = slope
        return (x >= 0).to(x.dtype)

    @staticmethod
    def backward(ctx, grad: Tensor):  # type: ignore[override]
        (x,) = ctx.saved_tensors
        return grad / (1.0 + ctx.slope * x.abs()) ** 2, None


def fast_sigmoid_spike(x: Tensor, slope: float = 10.0) -> Tensor:
    """Spike nonlinearity ``x >= 0`` with the fast-sigmoid surrogate gradient (Zenke & Ganguli).

    Args:
        x: membrane minus threshold, any shape, floating.
        slope: surrogate sharpness k (1/threshold units); the backward pass uses 1 / (1 + k|x|)^2.

    Returns:
        0/1 tensor of ``x``'s shape and dtype.

    Example:
        >>> fast_sigmoid_spike(torch.tensor([-0.5, 0.0, 0.5]))
        tensor([0., 1., 1.])
    """
    return _FastSigmoidSpike.apply(x, slope)


def lif_sequence(current: Tensor, beta: float, threshold: float = 1.0, slope: float = 10.0) -> Tensor:
    """Run leaky integrate-and-fire neurons over time.

    ``u[t] = beta * u[t-1] + I[t]``; a spike ``s[t] = u[t] >= threshold`` subtracts ``threshold``
    (soft reset, so supra-threshold charge is kept, as in the camera's own IF pixels).

    Args:
        current: float ``[B, T, ...]`` input current per frame (threshold units).
        beta: membrane decay per readout frame, in (0, 1].
        threshold: firing threshold, > 0.
        slope: fast-sigmoid surrogate slope, > 0.

    Returns:
        float 0/1 spikes ``[B, T, ...]``.

    Raises:
        ValueError: ``current`` has fewer than 2 dims, or beta / threshold / slope out of range.

    Example:
        >>> lif_sequence(torch.full((1, 4, 1), 0.6), beta=1.0)[0, :, 0]
        tensor([0., 1., 0., 1.])
    """
    if current.ndim < 2:
        raise ValueError(f"current must be [B, T, ...], got shape {list(current.shape)}")
    if not 0.0 < beta <= 1.0:
        raise ValueError(f"beta must be in (0, 1], got {beta}")
    if not threshold > 0.0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    if not slope > 0.0:
        raise ValueError(f"slope must be > 0, got {slope}")
    u = torch.zeros_like(current[:, 0])
    out = []
    # unbind, not current[:, t]: the backward of T separate slices writes T full-size zero
    # gradients (O(T^2) memory traffic, measured 60 % of an SNN step); unbind's backward stacks once
    for c in current.unbind(1):
        u = beta * u + c
        s = fast_sigmoid_spike(u - threshold, slope)
        u = u - s * threshold
        out.append(s)
    return torch.stack(out, dim=1)


class _LeNet5Layers(nn.Module):
    """The shared 32C5-AP2-64C5-AP2-FC256-FC10 layers (no nonlinearity here)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(1, 32, kernel_size=5)    # 28 -> 24
        self.conv2 = nn.Conv2d(32, 64, kernel_size=5)   # 12 -> 8
        self.fc1 = nn.Linear(64 * 4 * 4, 256)           # after the second 2x2 average pool
        self.fc2 = nn.Linear(256, 10)


class LeNet5ANN(_LeNet5Layers):
    """LeNet-5 with ReLU on the TFW rate image.

    Convention: input ``[B, T, 1, 28, 28]`` bool or float spikes; output logits float32 ``[B, 10]``.

    Args:
        input_scale: fixed constant multiplying the rate image (spikes/frame), > 0.

    Example:
        >>> LeNet5ANN()(torch.zeros(2, 40, 1, 28, 28, dtype=torch.bool)).shape
        torch.Size([2, 10])
    """

    variant = "ann"

    def __init__(self, input_scale: float = 1.0) -> None:
        super().__init__()
        if not (isinstance(input_scale, (int, float)) and math.isfinite(input_scale) and input_scale > 0):
            raise ValueError(f"input_scale must be a finite number > 0 (a config may say 'auto'), got {input_scale!r}")
        self.input_scale = float(input_scale)

    def hparams(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this model with :func:`build_model`."""
        return {"input_scale": self.input_scale}

    def forward(self, spikes: Tensor) -> Tensor:
        x = tfw_rate(check_spikes(spikes)) * self.input_scale
        x = F.avg_pool2d(F.relu(self.conv1(x)), 2)
        x = F.avg_pool2d(F.relu(self.conv2(x)), 2)
        x = F.relu(self.fc1(x.flatten(1)))
        return self.fc2(x)


class LeNet5SNN(_LeNet5Layers):
    """LeNet-5 with LIF neurons run over the T readout frames (surrogate-gradient training).

    The conv, pooling and FC layers are stateless and linear, so they are applied to all frames
    at once (``[B*T, ...]``); only the LIF membranes loop over frames.

    Convention: input ``[B, T, 1, 28, 28]`` bool or float spikes; output logits float32 ``[B, 10]``
    (mean over T of the FC10 current).

    Args:
        input_scale: fixed constant multiplying each frame's spikes, > 0.
        beta: membrane decay per frame, in (0, 1].
        threshold: LIF threshold, > 0.
        surrogate_slope: fast-sigmoid slope, > 0.
        weight_gain: factor on PyTorch's default initial weights of conv1, conv2 and fc1, > 0.
            With the default init (gain 1) the deeper layers of a threshold-1 LIF net stay silent
            on MNIST spikes (measured: fc1 fires 0.0 spikes/frame), so the output ignores the
            input at the start of training; gain 3 gives about 0.13-0.15 spikes/frame in every
            layer on SpikingSIM-rate digits with ``input_scale`` 2. Initialisation only.

    Example:
        >>> LeNet5SNN()(torch.zeros(2, 8, 1, 28, 28, dtype=torch.bool)).shape
        torch.Size([2, 10])
    """

    variant = "snn"

    def __init__(self, input_scale: float = 1.0, beta: float = 0.9, threshold: float = 1.0,
                 surrogate_slope: float = 10.0, weight_gain: float = 3.0) -> None:
        super().__init__()
        for key, val in (("input_scale", input_scale), ("threshold", threshold),
                         ("surrogate_slope", surrogate_slope), ("weight_gain", weight_gain)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"{key} must be a finite number > 0, got {val!r}")
        if not (isinstance(beta, (int, float)) and 0.0 < beta <= 1.0):
            raise ValueError(f"beta must be in (0, 1], got {beta!r}")
        self.input_scale = float(input_scale)
        self.beta = float(beta)
        self.threshold = float(threshold)
        self.surrogate_slope = float(surrogate_slope)
        self.weight_gain = float(weight_gain)
        with torch.no_grad():
            for layer in (self.conv1, self.conv2, self.fc1):
                layer.weight.mul_(self.weight_gain)

    def hparams(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this model with :func:`build_model`."""
        return {"input_scale": self.input_scale, "beta": self.beta, "threshold": self.threshold,
                "surrogate_slope": self.surrogate_slope, "weight_gain": self.weight_gain}

    def _lif(self, current: Tensor, b: int, t: int) -> Tensor:
        s = lif_sequence(current.reshape(b, t, *current.shape[1:]), self.beta, self.threshold,
                         self.surrogate_slope)
        return s.reshape(b * t, *current.shape[1:])

    def forward(self, spikes: Tensor) -> Tensor:
        x = check_spikes(spikes) * self.input_scale
        b, t = x.shape[:2]
        x = x.reshape(b * t, 1, *INPUT_SHAPE)
        x = F.avg_pool2d(self._lif(self.conv1(x), b, t), 2)
        x = F.avg_pool2d(self._lif(self.conv2(x), b, t), 2)
        x = self._lif(self.fc1(x.flatten(1)), b, t)
        return self.fc2(x).reshape(b, t, 10).mean(dim=1)


_CLASSES = {"ann": LeNet5ANN, "snn": LeNet5SNN}


def build_model(variant: str, *, seed: int | None = 0, **kwargs: Any) -> nn.Module:
    """Build a LeNet-5 variant with a reproducible initialisation.

    Args:
        variant: ``"ann"`` or ``"snn"`` (see the module docstring).
        seed: initialisation seed. The weights are drawn under ``torch.random.fork_rng`` with
            ``torch.manual_seed(seed)``, so the caller's global RNG state is left untouched.
            ``None`` uses (and advances) the global RNG, for callers that load a state dict next.
        **kwargs: the variant's hyper-parameters (``input_scale``; for ``snn`` also ``beta``,
            ``threshold``, ``surrogate_slope``, ``weight_gain``).

    Returns:
        An ``nn.Module`` on the CPU mapping ``[B, T, 1, 28, 28]`` spikes to ``[B, 10]`` logits, with
        ``.variant`` and ``.hparams()``.

    Raises:
        ValueError: unknown variant, unknown keyword, or an out-of-range hyper-parameter.

    Example:
        >>> count_parameters(build_model("ann", seed=0))
        317066
    """
    if variant not in _CLASSES:
        raise ValueError(f"variant must be one of {list(VARIANTS)}, got {variant!r}")
    cls = _CLASSES[variant]
    allowed = set(cls.__init__.__code__.co_varnames[1:cls.__init__.__code__.co_argcount])
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"model kwargs {unknown} are not accepted by variant {variant!r} "
                         f"(accepted: {sorted(allowed)})")
    if seed is None:
        return cls(**kwargs)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return cls(**kwargs)


def resolve_input_scale(model_cfg: dict[str, Any], camera: Any) -> dict[str, Any]:
    """The model config with ``input_scale: auto`` replaced by 1 / the training camera's white rate.

    White rate: :meth:`spikingsim.simulation.camera.Camera.expected_rate` at G = 1 (spikes/frame,
    closed form through the camera's effects: display curve, exposure gain, fixed patterns, dark
    spikes). ``spikingsim`` gives 0.4996, so 2.0015; a rate code with one spike per frame at white
    (``pss-lee2020``) gives 1.0; a dim monitor at 0.30 spikes/frame gives 3.33. The scale is a
    property of the training data, fixed before training and never fitted to a test set.

    Args:
        model_cfg: ``model`` section (``variant``, ``input_scale``, ...); returned unchanged when
            ``input_scale`` is not ``"auto"``.
        camera: the training data's camera: preset name, camera YAML path, config mapping or
            ``Camera``; ``None`` when unknown (an error if ``auto`` needs it).

    Raises:
        ValueError: ``auto`` without a camera, or a camera whose white rate is not > 0.
    """
    cfg = dict(model_cfg)
    if cfg.get("input_scale") != "auto":
        return cfg
    if camera is None:
        raise ValueError("model.input_scale 'auto' needs the training data's camera (a 'camera' data spec, "
                         "or an HDF5 file whose attributes hold its camera config); give a number instead")
    from spikingsim.simulation.camera import load_camera

    white = float(load_camera(camera).expected_rate(1.0))
    if not (math.isfinite(white) and white > 0):
        raise ValueError(f"model.input_scale 'auto': camera {camera!r} gives white rate {white!r} spikes/frame, "
                         f"not > 0; give a number instead")
    cfg["input_scale"] = 1.0 / white
    return cfg


def count_parameters(model: nn.Module) -> int:
    """Number of trainable scalar parameters of ``model``.

    Example:
        >>> count_parameters(nn.Linear(3, 2))
        8
    """
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
