"""Dataset loaders: KITTI odometry, image folders with poses or a loop matrix, multi-traverse sequences."""
