# The SNN variant of configs/reproduce_generalization.yaml, as a REDUCED CPU RUN (no GPU here): the
# spiking LeNet-5 (LIF neurons over the 40 frames, surrogate gradient) costs ~40x the ANN per
# sample on a CPU (measured ~12 s per batch of 64 under load 5), so: the paper's three simulators
# in their published form, 1,000 training digits, 1 epoch, one seed, 500 emulated test digits.
#   python -m training.reproduce --config configs/reproduce_generalization_snn.yaml --out results/generalization_snn [--resume]
# On a GPU run the full study with model.variant: snn in reproduce_generalization.yaml instead.
# Every test set is EMULATED (MNIST test digits converted by a camera model), not a recording.
name: generalization_snn
description: >
  REDUCED CPU RUN of the SNN variant: LeNet-5 with LIF neurons trained on 1,000 MNIST training
  digits converted by each of the paper's three simulators as published (40 frames), 1 epoch,
  seed 0; tested on 500 digits of the emulated spike-MNIST.
model:
  variant: snn
  input_scale: auto     # 1 / the training simulator's white rate, as the ANN run
train:
  epochs: 1
  batch_size: 64
  lr: 0.001
  schedule: cosine
  device: auto
  amp: true
  log_every: 10
seeds: [0]
simulators: [pss-lee2020, ifm-zhao2021, spikingsim]
training_data:
  split: train
  limit: 1000
  subset_seed: 0
  frames: 40
  seed: 1000
test_sets:
  - {name: "spike-MNIST (emulated), 500 digits", camera: emulated_vidar_monitor, split: test,
     limit: 500, subset_seed: 2022, frames: 40, seed: 7}
mnist_root: null
cache_data: true
threads: 1              # see reproduce_generalization.yaml
