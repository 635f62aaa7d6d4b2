# EMULATED test camera (not a recording): digits projected in a lit room, exposure set for the room:
# white near the one-spike-per-frame readout limit (0.85 spikes/frame), a projector's black in
# ambient light 12 % of white (an ANSI contrast below 10:1), gamma 1.8, slight defocus.
name: overexposed_projector
base: integrate-and-fire
reading: >
  EMULATED. Projector in a lit room: black 12 % of white, gamma 1.8; white at 0.85 spikes/frame;
  blur 1.0 px; pixel gain non-uniformity 2 %; threshold noise 0.015; subtractive reset. No N2.
sensor: {substeps: 125}
reset: subtract
init: uniform-potential
exposure_gain: 1.72
sensor_seed: 109
effects:
  - {name: display, black: 0.12, white: 1.0, gamma: 1.8}
  - {name: blur, sigma_px: 1.0}
  - {name: gain_fpn, sigma: 0.02}
  - {name: threshold_noise, sigma: 0.015}
