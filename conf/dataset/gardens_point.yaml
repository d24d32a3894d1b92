# Gardens Point Walking: day_left, then day_right (200 frames each, 960x540); frame i of one side
# shows place i of the other (+-2 frames). Fitted descriptors learn on Nordland's summer traverse.
defaults:
  - traverses
  - _self_
label: gardens_point
folders:
  - ${lcdzoo_data:gardens_point/day_left}
  - ${lcdzoo_data:gardens_point/day_right}
tolerance: 2
train_folders:
  - ${lcdzoo_data:nordland/summer}
train_stride: 2
