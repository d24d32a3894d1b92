# @package _global_
# The appearance-change board, one sweep:
#   python -m lcdzoo -m +experiment=appearance
#   python -m lcdzoo.leaderboard publish outputs/leaderboard outputs/appearance
# The generated world driven twice over the same route: day then night (the hard case), day then day
# (the control) and the four seasons; every single-frame descriptor on faiss_flat (dbow on its
# inverted file). Two jobs at a time, cores / jobs threads each, like the leaderboard sweep.
defaults:
  - override /hydra/launcher: joblib

hydra:
  sweeper:
    params:
      dataset: world_day_night,world_day_day,world_seasons
      +method: thumbnail_flat,dbow,netvlad_flat,gem_flat
  sweep:
    dir: outputs/appearance
    subdir: ${lcdzoo_or:${dataset.label},${dataset.name}}/${descriptor.name}_${index.name}${lcdzoo_filter_suffix:${filter}}
  launcher:
    n_jobs: 2

eval:
  progress: false
  threads: ${lcdzoo_threads_per_job:${hydra:launcher.n_jobs}}
