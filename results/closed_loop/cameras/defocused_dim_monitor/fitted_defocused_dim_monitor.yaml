# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/defocused_dim_monitor/mosaic.npz --model spikingsim --json results/closed_loop/cameras/defocused_dim_monitor/diagnosis.json --report results/closed_loop/cameras/defocused_dim_monitor/diagnosis --camera-out results/closed_loop/cameras/defocused_dim_monitor/fitted_defocused_dim_monitor.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add blur, add threshold_noise, add display, add row_fpn; held-out gap 762.16 -> 88.90 (same-camera simulations score 9.62).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_defocused_dim_monitor
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add blur {''sigma_px'':
  1.5996846569526337}; add threshold_noise {''sigma'': 0.07352200923795157}; add display
  {''black'': 0.07287411665976183, ''white'': 1.0, ''gamma'': 1.9937500559197396};
  add row_fpn {''sigma'': 0.0033145200429242636}. Held-out gap 762.2 -> 88.9.'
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
exposure_gain: 0.6190245930885622
sensor_seed: 0
effects:
- name: blur
  sigma_px: 1.5996846569526337
- name: threshold_noise
  sigma: 0.07352200923795157
- name: row_fpn
  sigma: 0.0033145200429242636
- name: display
  black: 0.07287411665976183
  white: 1.0
  gamma: 1.9937500559197396
