descriptor:
  name: thumbnail
  size:
  - 64
  - 32
  patch: 8
index:
  name: faiss_flat
  metric: ip
  kernel: faiss
  batch_block: 4194304
dataset:
  name: traverses
  label: nordland
  folders:
  - /work/shared/datasets/nordland/summer
  - /work/shared/datasets/nordland/winter
  tolerance: 1
  drop_first: 17
  grey: false
  train_folders:
  - /work/shared/datasets/gardens_point/day_left
  - /work/shared/datasets/gardens_point/day_right
  train_stride: 1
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
  threads: 0
  batch_size: 16
  max_frames: 0
  fit_on: training
  progress: false
filter:
  name: none
