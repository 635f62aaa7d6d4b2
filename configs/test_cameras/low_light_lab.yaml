# EMULATED test camera (not a recording): printed digits filmed in a dim lab, the exposure a short
# 1 ms sample allows indoors: white at 0.17 spikes/frame, about 7 spikes per pixel per sample.
# Paper black 3 %, linear print; 100 Hz (50 Hz mains) flicker; a slightly warm sensor.
name: low_light_lab
base: integrate-and-fire
reading: >
  EMULATED. Printed digits in a dim lab: white at 0.17 spikes/frame; paper black 3 %, gamma 1;
  100 Hz flicker depth 0.1, phase 0; dark current 0.004 spikes/frame with 30 % per-pixel spread;
  threshold noise 0.03; reset to zero. No N2.
sensor: {substeps: 125}
reset: zero
init: uniform-potential
exposure_gain: 0.34
sensor_seed: 108
effects:
  - {name: display, black: 0.03, white: 1.0, gamma: 1.0}
  - {name: flicker, frequency_hz: 100, depth: 0.1, phase: 0.0}
  - {name: dark_current, rate: 0.004, spread: 0.3}
  - {name: threshold_noise, sigma: 0.03}
