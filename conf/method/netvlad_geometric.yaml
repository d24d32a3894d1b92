# @package _global_
# NetVLAD + faiss_flat, each query's candidates checked geometrically (filter=geometric: ORB, MAGSAC,
# re-ranked by inliers, the retrieval score kept): NetVLAD's pipeline under viewpoint change without a
# sequence (Gardens Point: per-query maxR@100%P at K=1 0.045 -> 0.070). Nordland's 64x32 frames are
# resized to a long side of 128 px, every other dataset runs at 640 px (as netvlad_flat).
defaults:
  - override /descriptor: netvlad
  - override /index: faiss_flat
  - override /filter: geometric
descriptor:
  long_side: ${lcdzoo_by_dataset:${lcdzoo_or:${dataset.label},${dataset.name}},640,'nordland=128'}
