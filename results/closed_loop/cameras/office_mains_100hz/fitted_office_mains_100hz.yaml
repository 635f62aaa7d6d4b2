# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/office_mains_100hz/mosaic.npz --model spikingsim --json results/closed_loop/cameras/office_mains_100hz/diagnosis.json --report results/closed_loop/cameras/office_mains_100hz/diagnosis --camera-out results/closed_loop/cameras/office_mains_100hz/fitted_office_mains_100hz.yaml
# Joint fit and backward elimination: remove shot_noise, add blur, add nonlinearity, add gain_fpn, add hot_pixels; held-out gap 847.44 -> 272.38 (same-camera simulations score 9.94).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_office_mains_100hz
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove shot_noise; add blur {''sigma_px'': 1.6169241878030363};
  add nonlinearity {''gamma'': 1.9579222698103174}; add gain_fpn {''sigma'': 0.002970247451663278};
  add hot_pixels {''fraction'': 0.010572807969735443, ''extra_rate'': 0.05026535197110897,
  ''spread'': 0.5160233712066222}. Held-out gap 847.4 -> 272.4.'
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
exposure_gain: 1.9371912490393988
sensor_seed: 0
effects:
- name: blur
  sigma_px: 1.6169241878030363
- name: gain_fpn
  sigma: 0.002970247451663278
- name: nonlinearity
  gamma: 1.9579222698103174
- name: hot_pixels
  fraction: 0.010572807969735443
  extra_rate: 0.05026535197110897
  spread: 0.5160233712066222
- name: dark_spikes
  mu: 550.2897631882801
  sigma: 196.5320582815286
