# PSS (Lee et al.): a Bernoulli rate code, not a sensor model.
name: pss
base: bernoulli
reading: >
  Poisson spike stream as a Bernoulli rate code: each pixel-frame spikes independently with
  probability equal to the Eq. 6 drive (same mapping as the IF models, 0.496 at G = 1), so the
  three models share the mean rate and differ only in spike statistics.
sensor:
  substeps: 125
effects: []
