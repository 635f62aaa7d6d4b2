name: emulated_gap
description: 'Train LeNet-5 (32C5-AP2-64C5-AP2-FC256-FC10, ANN on the TFW rate image)
  on 10,000 MNIST training digits converted by PSS, IFM and SpikingSIM (40 frames
  = 1 ms), test on the emulated spike-MNIST (the paper''s 100-digit protocol and all
  10,000 test digits).

  '
model:
  variant: ann
  input_scale: 2.0
train:
  epochs: 3
  batch_size: 64
  lr: 0.001
  schedule: cosine
  device: auto
  amp: true
  log_every: 50
seeds:
- 0
simulators:
- spikingsim
- results/emulated_gap/fitted_to_emulated.yaml
- configs/cameras/vidar_calibrated.yaml
- configs/cameras/emulated_vidar_monitor.yaml
training_data:
  split: train
  limit: 10000
  subset_seed: 0
  frames: 40
  seed: 1000
test_sets:
- name: spike-MNIST (emulated), 100 digits
  camera: configs/cameras/emulated_vidar_monitor.yaml
  split: test
  limit: 100
  subset_seed: 2022
  frames: 40
  seed: 7
- name: spike-MNIST (emulated), 10000 digits
  camera: configs/cameras/emulated_vidar_monitor.yaml
  split: test
  limit: null
  frames: 40
  seed: 7
mnist_root: null
cache_data: true
threads: 1
