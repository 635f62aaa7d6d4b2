"""training: the LeNet-5 generalization experiment of the SpikingSIM paper (Sec. IV-B).

Train LeNet-5 (32C5-AP2-64C5-AP2-FC256-FC10) on MNIST converted to spikes by a simulator
(``pss``, ``ifm``, ``spikingsim`` or a camera YAML), then test it on spikes recorded (or, here,
emulated) by a different camera.

Modules (one concept each):

- :mod:`training.models`: the two LeNet-5 variants (``ann`` on the TFW rate image, ``snn`` with
  leaky integrate-and-fire neurons) and :func:`~training.models.build_model`.
- :mod:`training.data`: spike datasets for training and testing (simulated on the fly, HDF5 files,
  folders of real recordings).
- :mod:`training.train`: the seeded, resumable training loop and ``python -m training.train``.
- :mod:`training.evaluate`: accuracy with a Wilson 95% interval and ``python -m training.evaluate``.
- :mod:`training.reproduce`: the whole experiment and ``python -m training.reproduce``.
"""
