"""NetVLAD descriptor plugin for lcdzoo: EfficientNet-Lite0 (packaged ImageNet weights) or VGG16 (a
user-given Pitts30k checkpoint) features aggregated by a NetVLAD layer, optionally PCA-whitened."""
