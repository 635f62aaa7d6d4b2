# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/emulated_gap/emulated_mnist_mosaic.npz --model spikingsim --json results/emulated_gap/diagnosis.json --report results/emulated_gap/diagnosis --camera-out results/emulated_gap/fitted_to_emulated.yaml
# Forward selection: add hot_pixels; held-out gap 781.46 -> 520.35 (same-camera simulations score 11.00).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_to_emulated
base: integrate-and-fire
reading: 'Calibrated to emulated_mnist_mosaic.npz by `spikingsim diagnose` against
  model ''spikingsim'' (reference: image): add hot_pixels {''fraction'': 0.10056898488747147,
  ''extra_rate'': 0.03320763640242513, ''spread'': 0.5853407055860891}. Held-out gap
  781.5 -> 520.3.'
sensor:
  eta: 1.09e-13
  lambda_: 0.000183
  capacitance_f: 1.5e-14
  vdd_v: 3.0
  vref_v: 1.0
  clock_hz: 10000000.0
  frame_period_s: 2.5e-05
  substeps: 125
  height: 250
  width: 400
reset: zero
init: uniform-potential
exposure_gain: 0.8599535311823447
sensor_seed: 0
effects:
- name: shot_noise
  photons_per_spike: 187245.0
- name: dark_spikes
  mu: 140.0
  sigma: 50.0
- name: hot_pixels
  fraction: 0.10056898488747147
  extra_rate: 0.03320763640242513
  spread: 0.5853407055860891
