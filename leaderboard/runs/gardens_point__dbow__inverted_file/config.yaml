descriptor:
  name: dbow
  n_features: 1000
  scale_factor: 1.2
  n_levels: 8
  fast_threshold: 20
  edge_threshold: 31
  patch_size: 31
  min_side: 240
  k: 10
  depth: 6
  weighting: tf_idf
  max_iterations: 20
  seed: 0
  max_training_images: 500
  direct_index_level: 2
  vocabulary: ''
  vocabulary_format: auto
index:
  name: inverted_file
  scoring: l1
  normalise_by_previous: false
  min_previous_score: 0.005
  buffer_rows: 256
dataset:
  name: traverses
  label: gardens_point
  folders:
  - /work/shared/datasets/gardens_point/day_left
  - /work/shared/datasets/gardens_point/day_right
  tolerance: 2
  drop_first: 0
  grey: false
  train_folders: []
  train_stride: 1
  train_dataset:
    name: world
    label: world_960x540
    seed: 1
    width: 960
    height: 540
    route: tour
    n_frames: 1000
    progress: false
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
