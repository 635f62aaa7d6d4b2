# SpikingSIM as the released script (Source/sim.py of the paper's repository) runs it.
name: released-code
base: integrate-and-fire
reading: >
  Released script: 250 substeps of delta_t = 0.2 us per readout frame (twice the paper's
  charge: G = 1 -> 0.993 spikes/frame); in the first frame G is replaced by a random U(0, 1)
  value per pixel and the potential starts at 0 (the script's random initialisation); reset to
  zero. Its diffuse noise (+-0.0005 on G at Poisson(25)-spaced substeps) is negligible and is
  represented by the same shot-noise stand-in as the paper preset; its inherent noise chain over
  the flattened (H, W, T) array is represented per pixel (same 1/140 rate). Images are not
  max-normalised here: do that before calling, as the script does, if you want it.
sensor:
  substeps: 250
reset: zero
init: random-first-frame
effects:
  - {name: shot_noise, photons_per_spike: 187245}
  - {name: dark_spikes, mu: 140, sigma: 50}
