# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/vidar_like_monitor/mosaic.npz --model spikingsim --json results/closed_loop/cameras/vidar_like_monitor/diagnosis.json --report results/closed_loop/cameras/vidar_like_monitor/diagnosis --camera-out results/closed_loop/cameras/vidar_like_monitor/fitted_vidar_like_monitor.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add threshold_noise, add blur, add display; held-out gap 803.74 -> 121.10 (same-camera simulations score 9.39).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_vidar_like_monitor
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add threshold_noise {''sigma'':
  0.03997469148686353}; add blur {''sigma_px'': 0.8572950085716164}; add display {''black'':
  0.05704617252752898, ''white'': 1.0, ''gamma'': 1.853706016829111}. Held-out gap
  803.7 -> 121.1.'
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
exposure_gain: 0.720369630171962
sensor_seed: 0
effects:
- name: blur
  sigma_px: 0.8572950085716164
- name: threshold_noise
  sigma: 0.03997469148686353
- name: display
  black: 0.05704617252752898
  white: 1.0
  gamma: 1.853706016829111
