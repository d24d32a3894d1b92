# @package _global_
# GeM over EfficientNet-Lite0 (ImageNet weights from PyPI, offline) + faiss_flat: the cheap, strong
# offline baseline. Nordland's 64x32 frames are resized to a long side of 128 px (as netvlad's are).
defaults:
  - override /descriptor: gem
  - override /index: faiss_flat
descriptor:
  long_side: ${lcdzoo_by_dataset:${lcdzoo_or:${dataset.label},${dataset.name}},640,'nordland=128'}
