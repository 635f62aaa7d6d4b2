# Fitted by `spikingsim diagnose` against model 'ifm' (reference: estimated from the reference window).
# Command: spikingsim diagnose vidar_outdoor_static.npz --model ifm --json results/diagnosis/real_ifm/diagnosis.json --report results/diagnosis/real_ifm --camera-out spikingsim/presets/vidar_calibrated.yaml
# Forward selection: add threshold_noise; held-out gap 62.96 -> 45.11 (same-camera simulations score 5.63).
# Not identifiable from this recording (no reference image), left as in the model: gain_fpn, column_fpn, dark_current, hot_pixels, reset_loss, blur, nonlinearity, display.
# Exposure gain: none needed: without a reference image the luminance of every recording is estimated from its own reference window through the camera's closed-form rate curve, which absorbs the global gain.
# Why the ifm-based fit: diagnosed against the paper's `spikingsim` model the same recording gives
# held-out gap 538.0 -> 79.3 (remove dark_spikes, add threshold_noise sigma 0.0154; null 8.8, see
# results/diagnosis/real_spikingsim/), against `ifm` 63.0 -> 45.1 (null 5.6): the real pixels fire
# with subtractive-reset regularity (ISIs alternate n / n+1 frames; the quoted ISI CV ~0.07 is frame
# quantisation) and with no dark spikes. threshold_noise and shot_noise tie here (ISI CV ~1 %, where
# their skewness differs by 0.02); the tie-break on the unused data picked threshold_noise. What is
# left (columns 354-356, a pixel cluster at rows 0-4, cols 43-46 changing rate between windows) is
# not a library effect identifiable without a reference image. The absolute exposure gain is not
# measurable without a reference image (1.0 = nominal Eq. 6).
# Re-checked 2026-12-22, after the diagnosis learnt to leave out moving texture and to keep bright
# pixels below G = 1: as the model itself (`--model vidar_calibrated`) it scores a held-out gap of
# 10.4 against a null of 6.2 and no effect adds significantly, so it is kept as fitted. Re-checked
# 2026-12-23 after the residual outlier and hot-pixel changes: 8.1 against 6.2, no effect added.
name: vidar_calibrated
base: integrate-and-fire
reading: 'Calibrated to vidar_outdoor_static.npz by `spikingsim diagnose` against
  model ''ifm'' (reference: estimated from the reference window): add threshold_noise
  {''sigma'': 0.010638068968652362}. Held-out gap 63.0 -> 45.1.'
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
reset: subtract
init: uniform-potential
exposure_gain: 1.0
sensor_seed: 0
effects:
- name: threshold_noise
  sigma: 0.010638068968652362
