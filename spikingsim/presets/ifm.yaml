# IFM (Zhao et al.): ideal integrate-and-fire, no noise.
name: ifm
base: integrate-and-fire
reading: >
  Ideal integrate-and-fire with the paper's brightness -> rate mapping (Eq. 6, 125 substeps):
  subtractive reset (the charge beyond theta is kept), random initial potential, no noise.
  The rate is exactly linear in G below saturation and zero at G = 0.
sensor:
  substeps: 125
reset: subtract
init: uniform-potential
effects: []
