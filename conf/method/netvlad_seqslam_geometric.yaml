# @package _global_
# NetVLAD + faiss_flat, sequence matching over the last 20 keyframes (filter=seqslam), then each
# sequence end checked geometrically (filter=geometric): appearance change and viewpoint change.
defaults:
  - override /descriptor: netvlad
  - override /index: faiss_flat
  - override /filter: [seqslam, geometric]
descriptor:
  long_side: ${lcdzoo_by_dataset:${lcdzoo_or:${dataset.label},${dataset.name}},640,'nordland=128'}
