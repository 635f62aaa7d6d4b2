# Fitted by `spikingsim diagnose` against model 'spikingsim' (reference: image).
# Command: spikingsim diagnose results/closed_loop/cameras/overexposed_projector/mosaic.npz --model spikingsim --json results/closed_loop/cameras/overexposed_projector/diagnosis.json --report results/closed_loop/cameras/overexposed_projector/diagnosis --camera-out results/closed_loop/cameras/overexposed_projector/fitted_overexposed_projector.yaml
# Joint fit and backward elimination: remove dark_spikes, remove shot_noise, add blur, add dark_current; held-out gap 964.71 -> 203.96 (same-camera simulations score 8.35).
# Exposure gain: mean rate on the fit window matched by bisection on the closed-form rate curve, corrected by one pilot simulation (and per candidate camera when its simulated mean still misses by > 0.1 %).
name: fitted_overexposed_projector
base: integrate-and-fire
reading: 'Calibrated to mosaic.npz by `spikingsim diagnose` against model ''spikingsim''
  (reference: image): remove dark_spikes; remove shot_noise; add blur {''sigma_px'':
  1.2782615881010708}; add dark_current {''rate'': 0.06993254475321803, ''spread'':
  0.0}. Held-out gap 964.7 -> 204.0.'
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
exposure_gain: 1.5730327971751132
sensor_seed: 0
effects:
- name: blur
  sigma_px: 1.2782615881010708
- name: dark_current
  rate: 0.06993254475321803
  spread: 0.0
