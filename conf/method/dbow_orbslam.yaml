# @package _global_
# ORB-SLAM's loop detector as one word: ORB + DBoW2-style vocabulary with its inverted file, ORB-SLAM's
# temporal consistency rule (covisibility groups reduced to frame windows), then geometric
# verification that reuses the descriptor's own ORB features (nothing detected twice).
defaults:
  - override /descriptor: dbow
  - override /index: inverted_file
  - override /filter: [temporal, geometric]
filter:
  temporal:
    rule: orbslam
