# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/low_light_lab/mosaic.npz --model spikingsim --json results/closed_loop/cameras/low_light_lab/diagnosis.json --report results/closed_loop/cameras/low_light_lab/diagnosis --camera-out results/closed_loop/cameras/low_light_lab/fitted_low_light_lab.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add blur; held-out gap 640.39 -> 291.81 (same-camera simulations score 10.61).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_low_light_lab
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add blur {''sigma_px'':
  0.861100443477119}. Held-out gap 640.4 -> 291.8.'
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
exposure_gain: 0.4354079934739626
sensor_seed: 0
effects:
- name: blur
  sigma_px: 0.861100443477119
