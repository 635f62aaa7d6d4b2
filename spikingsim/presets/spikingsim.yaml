# SpikingSIM, the paper's reading (Eq. 4: S = F(G + N1, T) + N2; Algorithm 1). Alias: "paper".
name: spikingsim
base: integrate-and-fire
reading: >
  Paper: Table I constants, eta = 1.09e-13 A/lx, lambda = 1.83e-4 (released script);
  delta_t = 2/CLK = 0.2 us, so Tr/delta_t = 125 substeps per readout frame (Algorithm 1 line 4
  read as Tr/delta_t, not T/delta_t), G = 1 -> 0.496 spikes/frame (Eq. 6). Reset to zero
  (line 7). Random initial potential V0 ~ U[0, theta). At most one spike per readout frame.
  N1 (Eq. 7) as zero-mean Poisson photon shot noise with the photo-electrons per discharge,
  theta*C_pd/q_e; N2 (Eq. 8) as per-pixel dark spikes with N(140, 50)-frame gaps, ORed in.
sensor:
  substeps: 125
reset: zero
init: uniform-potential
effects:
  - {name: shot_noise, photons_per_spike: 187245}
  - {name: dark_spikes, mu: 140, sigma: 50}
