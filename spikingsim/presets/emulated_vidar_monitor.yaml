# spike-MNIST (EMULATED): the reference camera that stands in for the paper's real spike-MNIST
# recording (a Vidar camera filming MNIST digits on a monitor), which is not available here.
# It is NOT a recording. Every parameter is either measured on
# shared/data/real/vidar_outdoor_static.npz or a stated assumption about the display; it has
# effects that none of the training simulators (pss, ifm, spikingsim) has.
name: emulated_vidar_monitor
base: integrate-and-fire
reading: >
  spike-MNIST (emulated). Vidar-like integrate-and-fire, 125 substeps, reset to zero.
  MEASURED on the real recording: ISI CV by brightness bin (0.034 / 0.071 / 0.103 / 0.127 at
  0.05-0.1 / 0.1-0.2 / 0.2-0.3 / 0.3-0.5 spikes/frame) is reproduced by a noise-free IF's frame
  quantization plus threshold noise sigma ~ 0.015 (sigma 0.05 overshoots every bin); no ISI shorter
  than half the pixel's median ISI (so no Gaussian-gap dark spikes, unlike the paper's N2);
  rates 0.04-0.67 spikes/frame with the 99th percentile at 0.38, so peak white maps to
  0.40 spikes/frame (exposure_gain 0.8). ASSUMED (display and optics, not identifiable from an
  outdoor scene): LCD black level 5 % of white and gamma 2.2; backlight PWM flicker at 240 Hz,
  depth 0.25; optical blur sigma 0.8 px; pixel gain non-uniformity 2 %; dark current 0.002
  spikes/frame (regular, integrating with the light).
sensor:
  substeps: 125
reset: zero
init: uniform-potential
exposure_gain: 0.8
sensor_seed: 2024
effects:
  - {name: display, black: 0.05, white: 1.0, gamma: 2.2}
  - {name: flicker, frequency_hz: 240, depth: 0.25, phase: 0.0}
  - {name: blur, sigma_px: 0.8}
  - {name: gain_fpn, sigma: 0.02}
  - {name: dark_current, rate: 0.002}
  - {name: threshold_noise, sigma: 0.015}
