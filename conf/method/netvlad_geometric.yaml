# @package _global_
# NetVLAD + faiss_flat, each query's candidates checked geometrically (filter=geometric).
defaults:
  - override /descriptor: netvlad
  - override /index: faiss_flat
  - override /filter: geometric
descriptor:
  long_side: ${lcdzoo_by_dataset:${lcdzoo_or:${dataset.label},${dataset.name}},640,'nordland=128'}
