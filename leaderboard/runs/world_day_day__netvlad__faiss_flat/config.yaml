descriptor:
  name: netvlad
  backbone: efficientnet_lite0
  checkpoint: ''
  layer: ''
  clusters: 64
  alpha: 0.0
  pca_dim: 1024
  whiten: true
  long_side: 640
  size: []
  batch_size: 8
  device: auto
  runtime: auto
  dtype: float32
  precision: ''
  threads: 0
  channels_last: true
  compile: false
  seed: 0
  fit_images: 1000
  features_per_image: 100
  kmeans_iters: 25
index:
  name: faiss_flat
  metric: ip
  kernel: faiss
  batch_block: 8388608
  precision: auto
  bf16_from: 4194304
dataset:
  name: world
  label: world_day_day
  preset: default
  seed: 0
  training_seed: 1
  appearance: mild
  width: 0
  height: 0
  colour: true
  n_frames: 0
  training_frames: 0
  twins: -1
  hfov: 81.6
  speed: 1.0
  traverses:
  - day
  - day
  route: tour
  progress: true
eval:
  top_k:
  - 1
  - 5
  - 10
  - 25
  exclusion: 100
  max_dist: 1.5
  max_angle: 0.3
  keyframe_stride: 1
  mode: stream
  warmup_frames: 5
  threads: 1
  batch_size: 16
  max_frames: 0
  fit_on: training
  progress: false
  pgo: false
  store: true
filter: {}
executor:
  name: local
pgo:
  kernel: dcs
  kernel_param: 0.0
  optimizer: lm
  threshold: null
  false_fraction: 0.0
  alignment: se3
  odometry: ''
  odometry_format: tum
  seed: 0
  write: true
  loop_sigma_t: 0.05
  loop_sigma_r_deg: 0.5
  false_loop_model: same_place
  max_iterations: 200
  drift:
    seed: 0
    trans_frac: 0.01
    trans_floor: 0.002
    yaw_deg_per_m: 0.1
    rot_floor_deg: 0.005
    rollpitch_ratio: 0.2
    yaw_bias_deg_per_m: 0.0
    up_axis: auto
overwrite: false
