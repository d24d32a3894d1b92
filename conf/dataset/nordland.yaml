# Nordland: the summer traverse, then the winter traverse (3576 frames each, 64x32).
# Winter frame i revisits summer frame i (+-1 frame). The first 17 frames of each season are
# nearly black (tunnel), so they are dropped. Fitted descriptors learn on Gardens Point's images,
# so the evaluated frames are never used for fitting.
defaults:
  - traverses
  - _self_
label: nordland
folders:
  - ${lcdzoo_data:nordland/summer}
  - ${lcdzoo_data:nordland/winter}
tolerance: 1
drop_first: 17
train_folders:
  - ${lcdzoo_data:gardens_point/day_left}
  - ${lcdzoo_data:gardens_point/day_right}
