# @package _global_
# SeqSLAM: thumbnails + faiss_flat, then sequence matching over the last 20 keyframes (filter=seqslam).
# The recommended pipeline under appearance change (Nordland, summer against winter).
defaults:
  - override /descriptor: thumbnail
  - override /index: faiss_flat
  - override /filter: seqslam
