# @package _global_
# The committed leaderboard as one sweep:
#   python -m lcdzoo -m +experiment=leaderboard
#   python -m lcdzoo.leaderboard publish outputs/leaderboard
# Every built-in method (conf/method/) on the default world, Nordland and Gardens Point. Two jobs at a
# time on the joblib launcher (hydra.launcher.n_jobs=N for more), each with cores / N threads, so the
# machine is never oversubscribed. The descriptor store encodes each (descriptor, dataset) once: the
# five netvlad presets after the first reuse its encodings.
defaults:
  - override /hydra/launcher: joblib

hydra:
  sweeper:
    params:
      dataset: world,nordland,gardens_point
      +method: thumbnail_flat,dbow,netvlad_flat,netvlad_ivf,netvlad_hnsw,netvlad_ivfpq,netvlad_sq8,netvlad_factory,gem_flat
  sweep:
    dir: outputs/leaderboard
    subdir: ${lcdzoo_or:${dataset.label},${dataset.name}}/${descriptor.name}_${index.name}${lcdzoo_filter_suffix:${filter}}
  launcher:
    n_jobs: 2

eval:
  progress: false
  threads: ${lcdzoo_threads_per_job:${hydra:launcher.n_jobs}}
