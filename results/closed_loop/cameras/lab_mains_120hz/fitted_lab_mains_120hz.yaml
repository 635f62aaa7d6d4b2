# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/lab_mains_120hz/mosaic.npz --model spikingsim --json results/closed_loop/cameras/lab_mains_120hz/diagnosis.json --report results/closed_loop/cameras/lab_mains_120hz/diagnosis --camera-out results/closed_loop/cameras/lab_mains_120hz/fitted_lab_mains_120hz.yaml
# Joint fit and backward elimination: remove shot_noise, add blur; held-out gap 912.49 -> 453.65 (same-camera simulations score 8.64).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_lab_mains_120hz
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove shot_noise; add blur {''sigma_px'': 2.9863850919030583}.
  Held-out gap 912.5 -> 453.6.'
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
exposure_gain: 1.074434731592574
sensor_seed: 0
effects:
- name: blur
  sigma_px: 2.9863850919030583
- name: dark_spikes
  mu: 889.1608648284747
  sigma: 317.55745172445523
