# @package _global_
# The recommended pipelines (conf/method/*_seqslam*, *_geometric, dbow_orbslam), each on the datasets
# where it makes sense; Hydra sweeps a cross product, so one sweep per dataset:
#   python -m lcdzoo -m +experiment=pipelines dataset=nordland +method=thumbnail_seqslam,netvlad_seqslam
#   python -m lcdzoo -m +experiment=pipelines dataset=gardens_point +method=netvlad_seqslam,netvlad_geometric,netvlad_seqslam_geometric,dbow_orbslam
#   python -m lcdzoo -m +experiment=pipelines dataset=world +method=dbow_orbslam
#   python -m lcdzoo -m +experiment=pipelines dataset=world_day_night +method=thumbnail_seqslam,netvlad_seqslam,dbow_orbslam
#   python -m lcdzoo.leaderboard publish outputs/pipelines   (leaderboard/make_runs.sh runs all four)
# Folders are named by the method (its filters are in the run name: dataset__descriptor__index__filters).
defaults:
  - override /hydra/launcher: joblib

hydra:
  sweep:
    dir: outputs/pipelines
    subdir: ${lcdzoo_or:${dataset.label},${dataset.name}}/${hydra:runtime.choices.method}
  launcher:
    n_jobs: 2

eval:
  progress: false
  threads: ${lcdzoo_threads_per_job:${hydra:launcher.n_jobs}}
