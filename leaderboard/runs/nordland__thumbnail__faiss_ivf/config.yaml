descriptor:
  name: thumbnail
  size:
  - 64
  - 32
  patch: 8
index:
  name: faiss_ivf
  factory: IVF{nlist},Flat
  metric: ip
  nprobe: 16
  efSearch: 64
  efConstruction: 40
  nlist: 0
  M: 32
  m: 32
  dout: 0
  train_on: training
  train_size: 20000
  prefix_size: 1000
  seed: 0
  device: cpu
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
