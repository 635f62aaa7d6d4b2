# Fitted by `spikingsim diagnose` against model 'ifm' (reference: estimated from the reference window).
# Command: spikingsim diagnose ../shared/data/real/vidar_outdoor_static.npz --model ifm --json results/diagnosis/real_ifm/diagnosis.json --report results/diagnosis/real_ifm --camera-out results/diagnosis/real_ifm/camera.yaml
# Joint fit and backward elimination: add threshold_noise; held-out gap 26.49 -> 12.40 (same-camera simulations score 6.30).
# Not identifiable from this recording (no reference image), left as in the model: gain_fpn, column_fpn, dark_current, hot_pixels, reset_loss, blur, nonlinearity, display, row_fpn, measured_fpn.
# Exposure gain: none needed: without a reference image the luminance of every recording is estimated from its own reference window through the camera's closed-form rate curve, which absorbs the global gain; the gain is only raised (at most 4x, see range_gain) until the brightest reference pixel (0.6727 spikes/frame) lies below G = 1, where the curve would clip it.
name: camera
base: integrate-and-fire
reading: 'Calibrated to vidar_outdoor_static.npz by `spikingsim diagnose` against
  model ''ifm'' (reference: estimated from the reference window): add threshold_noise
  {''sigma'': 0.008911931018828614}. Held-out gap 26.5 -> 12.4.'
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
exposure_gain: 1.3824360300657705
sensor_seed: 0
effects:
- name: threshold_noise
  sigma: 0.008911931018828614
