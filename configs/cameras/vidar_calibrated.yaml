# Fitted by `spikingsim diagnose` against model 'ifm' (reference: estimated from the reference window).
# Command: spikingsim diagnose ../shared/data/real/vidar_outdoor_static.npz --model ifm --json results/diagnosis/real_ifm/diagnosis.json --report results/diagnosis/real_ifm --camera-out configs/cameras/vidar_calibrated.yaml
# Forward selection: add shot_noise; held-out gap 21.13 -> 13.20 (same-camera simulations score 3.84).
# Not identifiable from this recording (no reference image), left as in the model: gain_fpn, column_fpn, dark_current, hot_pixels, reset_loss, blur, nonlinearity, display.
# Exposure gain: none needed: without a reference image the luminance of every recording is estimated from its own reference window through the camera's closed-form rate curve, which absorbs the global gain.
# Why the ifm-based fit: diagnosed against the paper's `spikingsim` model the same recording gives
# held-out gap 452.6 -> 52.6 (remove dark_spikes, add threshold_noise sigma 0.0115; null 6.9, see
# results/diagnosis/real_spikingsim/), against `ifm` 21.1 -> 13.2 (null 3.8): the real pixels fire
# with subtractive-reset regularity (ISIs alternate n / n+1 frames; the quoted ISI CV ~0.07 is frame
# quantisation) and with no dark spikes. The absolute exposure gain is not measurable without a
# reference image (1.0 = nominal Eq. 6).
name: vidar_calibrated
base: integrate-and-fire
reading: 'Calibrated to vidar_outdoor_static.npz by `spikingsim diagnose` against
  model ''ifm'' (reference: estimated from the reference window): add shot_noise {''photons_per_spike'':
  14370.344267718336}. Held-out gap 21.1 -> 13.2.'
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
- name: shot_noise
  photons_per_spike: 14370.344267718336
