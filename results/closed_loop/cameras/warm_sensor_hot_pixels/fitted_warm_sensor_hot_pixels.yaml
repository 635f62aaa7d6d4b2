# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/warm_sensor_hot_pixels/mosaic.npz --model spikingsim --json results/closed_loop/cameras/warm_sensor_hot_pixels/diagnosis.json --report results/closed_loop/cameras/warm_sensor_hot_pixels/diagnosis --camera-out results/closed_loop/cameras/warm_sensor_hot_pixels/fitted_warm_sensor_hot_pixels.yaml
# Joint fit and backward elimination: remove dark_spikes, add gain_fpn; held-out gap 644.65 -> 225.36 (same-camera simulations score 10.12).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_warm_sensor_hot_pixels
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; add gain_fpn {''sigma'': 0.22489623469557746}.
  Held-out gap 644.6 -> 225.4.'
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
exposure_gain: 0.8574045939519
sensor_seed: 0
effects:
- name: shot_noise
  photons_per_spike: 187245.0
- name: gain_fpn
  sigma: 0.22489623469557746
