# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/patterned_sensor/mosaic.npz --model spikingsim --json results/closed_loop/cameras/patterned_sensor/diagnosis.json --report results/closed_loop/cameras/patterned_sensor/diagnosis --camera-out results/closed_loop/cameras/patterned_sensor/fitted_patterned_sensor.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add display, add column_fpn; held-out gap 634.97 -> 106.84 (same-camera simulations score 9.49).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_patterned_sensor
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add display {''black'':
  0.09819840581557816, ''white'': 1.0, ''gamma'': 2.8292681868220537}; add column_fpn
  {''sigma'': 0.47021446319489757, ''offset_rate'': 0.0}. Held-out gap 635.0 -> 106.8.'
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
exposure_gain: 0.8156817512611767
sensor_seed: 0
effects:
- name: display
  black: 0.09819840581557816
  white: 1.0
  gamma: 2.8292681868220537
- name: column_fpn
  sigma: 0.47021446319489757
  offset_rate: 0.0
