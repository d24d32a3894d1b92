# The embedded world's tiny preset (~530 frames at 128x40, generates in a few seconds): tests and smoke runs.
defaults:
  - world
  - _self_

preset: tiny
label: world_tiny
