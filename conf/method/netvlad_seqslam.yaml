# @package _global_
# NetVLAD + faiss_flat, then sequence matching over the last 20 keyframes (filter=seqslam): NetVLAD's
# pipeline across seasons (Nordland). Nordland's 64x32 frames are resized to a long side of 128 px,
# every other dataset runs at 640 px (as netvlad_flat).
defaults:
  - override /descriptor: netvlad
  - override /index: faiss_flat
  - override /filter: seqslam
descriptor:
  long_side: ${lcdzoo_by_dataset:${lcdzoo_or:${dataset.label},${dataset.name}},640,'nordland=128'}
