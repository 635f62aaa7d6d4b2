# written by scripts/closed_loop.py
model:
  variant: ann
  input_scale: auto
train:
  epochs: 5
  batch_size: 64
  lr: 0.001
  schedule: cosine
  device: auto
  amp: true
  log_every: 50
seeds:
- 0
- 1
- 2
training_data:
  split: train
  limit: 10000
  subset_seed: 0
  frames: 40
  seed: 1000
mnist_root: null
cache_data: true
threads: 1
name: closed_loop
description: 'Closed loop: LeNet-5 trained on the baseline, on each camera fitted
  by the diagnosis and on each test camera itself (oracle); each tested on its camera.'
simulators:
- spikingsim
- results/closed_loop/cameras/defocused_dim_monitor/fitted_defocused_dim_monitor.yaml
- results/closed_loop/cameras/lab_mains_120hz/fitted_lab_mains_120hz.yaml
- results/closed_loop/cameras/low_light_lab/fitted_low_light_lab.yaml
- results/closed_loop/cameras/office_mains_100hz/fitted_office_mains_100hz.yaml
- results/closed_loop/cameras/overexposed_projector/fitted_overexposed_projector.yaml
- results/closed_loop/cameras/patterned_sensor/fitted_patterned_sensor.yaml
- results/closed_loop/cameras/pwm_monitor/fitted_pwm_monitor.yaml
- results/closed_loop/cameras/vidar_like_monitor/fitted_vidar_like_monitor.yaml
- results/closed_loop/cameras/warm_sensor_hot_pixels/fitted_warm_sensor_hot_pixels.yaml
- configs/test_cameras/defocused_dim_monitor.yaml
- configs/test_cameras/lab_mains_120hz.yaml
- configs/test_cameras/low_light_lab.yaml
- configs/test_cameras/office_mains_100hz.yaml
- configs/test_cameras/overexposed_projector.yaml
- configs/test_cameras/patterned_sensor.yaml
- configs/test_cameras/pwm_monitor.yaml
- configs/test_cameras/vidar_like_monitor.yaml
- configs/test_cameras/warm_sensor_hot_pixels.yaml
test_sets:
- name: defocused_dim_monitor (emulated)
  camera: configs/test_cameras/defocused_dim_monitor.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_defocused_dim_monitor
  - defocused_dim_monitor
- name: lab_mains_120hz (emulated)
  camera: configs/test_cameras/lab_mains_120hz.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_lab_mains_120hz
  - lab_mains_120hz
- name: low_light_lab (emulated)
  camera: configs/test_cameras/low_light_lab.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_low_light_lab
  - low_light_lab
- name: office_mains_100hz (emulated)
  camera: configs/test_cameras/office_mains_100hz.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_office_mains_100hz
  - office_mains_100hz
- name: overexposed_projector (emulated)
  camera: configs/test_cameras/overexposed_projector.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_overexposed_projector
  - overexposed_projector
- name: patterned_sensor (emulated)
  camera: configs/test_cameras/patterned_sensor.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_patterned_sensor
  - patterned_sensor
- name: pwm_monitor (emulated)
  camera: configs/test_cameras/pwm_monitor.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_pwm_monitor
  - pwm_monitor
- name: vidar_like_monitor (emulated)
  camera: configs/test_cameras/vidar_like_monitor.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_vidar_like_monitor
  - vidar_like_monitor
- name: warm_sensor_hot_pixels (emulated)
  camera: configs/test_cameras/warm_sensor_hot_pixels.yaml
  split: test
  limit: null
  subset_seed: 0
  frames: 40
  seed: 7
  simulators:
  - spikingsim
  - fitted_warm_sensor_hot_pixels
  - warm_sensor_hot_pixels
