# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/pwm_monitor/mosaic.npz --model spikingsim --json results/closed_loop/cameras/pwm_monitor/diagnosis.json --report results/closed_loop/cameras/pwm_monitor/diagnosis --camera-out results/closed_loop/cameras/pwm_monitor/fitted_pwm_monitor.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add blur, add display; held-out gap 760.78 -> 344.58 (same-camera simulations score 9.84).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_pwm_monitor
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add blur {''sigma_px'':
  1.5368059177239461}; add display {''black'': 0.01829357862545384, ''white'': 1.0,
  ''gamma'': 3.0974751117620754}. Held-out gap 760.8 -> 344.6.'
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
exposure_gain: 1.0743182361384362
sensor_seed: 0
effects:
- name: blur
  sigma_px: 1.5368059177239461
- name: display
  black: 0.01829357862545384
  white: 1.0
  gamma: 3.0974751117620754
