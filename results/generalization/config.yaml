# The generalization study made faithful (issue #13): every preset -- the paper's SpikingSIM, its
# released-code reading, the published baselines PSS (Lee et al. 2020) and IFM (Zhao et al.) and
# their Eq.-6-matched ablations pss / ifm -- trained with 3 seeds and tested on the emulated
# spike-MNIST, on a family of nine emulated test cameras (configs/test_cameras/) and on the
# camera calibrated to the real Vidar recording.
#   python -m training.reproduce --config configs/reproduce_generalization.yaml --out results/generalization [--resume]
# FULL ANN RUN: all 60,000 training digits, 5 epochs (as configs/reproduce_mnist.yaml), 3 seeds;
# every test set but the paper's 100-digit protocol has all 10,000 MNIST test digits.
# (~1 h on one core of the 2-core reference machine; `--resume` continues after a kill.)
# Every test set here is EMULATED (MNIST test digits converted by a camera model); none is a
# recording by a real spiking camera. A real spike-MNIST goes in as {name: ..., path: FOLDER_OR.h5}.
name: generalization
description: >
  LeNet-5 (32C5-AP2-64C5-AP2-FC256-FC10, ANN on the TFW rate image) trained on all 60,000
  MNIST training digits converted by each of six presets (40 frames = 1 ms), 5 epochs, seeds 0-2,
  each network's input scaled by 1 / its training simulator's white rate; tested on the
  emulated spike-MNIST (100 and 10,000 digits), nine emulated test cameras and vidar_calibrated
  (10,000 digits each).
model:
  variant: ann          # the SNN variant: configs/reproduce_generalization_snn.yaml (reduced)
  input_scale: auto     # 1 / the training simulator's white rate (2.0 for spikingsim, 1.0 for
                        # pss-lee2020): each network sees its own training data on [0, 1]
train:
  epochs: 5
  batch_size: 64
  lr: 0.001
  schedule: cosine
  device: auto
  amp: true
  log_every: 50
seeds: [0, 1, 2]
simulators: [pss-lee2020, ifm-zhao2021, spikingsim, released-code, pss, ifm]
training_data:
  split: train
  limit: null           # all 60,000 training digits
  subset_seed: 0
  frames: 40            # 1 ms at Tr = 25 us, as in the paper
  seed: 1000            # simulation seed, the same for every simulator (paired comparison)
test_sets:
  - {name: "spike-MNIST (emulated), 100 digits", camera: emulated_vidar_monitor, split: test,
     limit: 100, subset_seed: 2022, frames: 40, seed: 7}     # the paper's protocol: 100 random digits
  - {name: "spike-MNIST (emulated), 10000 digits", camera: emulated_vidar_monitor, split: test,
     limit: null, frames: 40, seed: 7}
  - {name: "office_mains_100hz (emulated)", camera: configs/test_cameras/office_mains_100hz.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "lab_mains_120hz (emulated)", camera: configs/test_cameras/lab_mains_120hz.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "pwm_monitor (emulated)", camera: configs/test_cameras/pwm_monitor.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "warm_sensor_hot_pixels (emulated)", camera: configs/test_cameras/warm_sensor_hot_pixels.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "patterned_sensor (emulated)", camera: configs/test_cameras/patterned_sensor.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "defocused_dim_monitor (emulated)", camera: configs/test_cameras/defocused_dim_monitor.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "vidar_like_monitor (emulated)", camera: configs/test_cameras/vidar_like_monitor.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "low_light_lab (emulated)", camera: configs/test_cameras/low_light_lab.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "overexposed_projector (emulated)", camera: configs/test_cameras/overexposed_projector.yaml,
     split: test, limit: null, frames: 40, seed: 7}
  - {name: "vidar_calibrated (emulated)", camera: vidar_calibrated, split: test, limit: null,
     frames: 40, seed: 7}
mnist_root: null        # spikingsim.data.datasets default (~/.cache/spikingsim)
cache_data: true        # converted sets cached as HDF5 in OUT/data/
# torch CPU threads. 1, because with other jobs on the 2 cores two OpenMP threads spin-wait on
# each other: measured 8-20x slower than one thread (simulating 2,000 digits: 16-39 s vs 2-2.5 s;
# a training step: 0.26 s vs 0.026 s). On an idle machine pass --threads 2 for a little more speed.
threads: 1
