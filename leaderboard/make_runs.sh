#!/usr/bin/env bash
# The runs behind the committed leaderboard, then `publish`: Hydra sweeps (conf/experiment/leaderboard.yaml:
# every method on world, Nordland, Gardens Point; appearance.yaml: day/night, day/day, seasons; pipelines.yaml:
# the recommended pipelines where each makes sense).
# From the repository root:
#   bash leaderboard/make_runs.sh                        # every built-in method on world, Nordland, Gardens Point
#   bash leaderboard/make_runs.sh dataset=gardens_point  # any override narrows or changes the sweep
# Two jobs at a time (hydra.launcher.n_jobs=N), each with cores / N threads. The descriptor store encodes
# each (descriptor, dataset) once, so netvlad's six Faiss presets on a dataset share one encoding pass; a
# run folder that is already complete is left as it is, so an interrupted sweep picks up where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
"$PY" -m lcdzoo -m +experiment=leaderboard "$@"
"$PY" -m lcdzoo -m +experiment=appearance "$@"
# the recommended pipelines, one sweep per dataset (conf/experiment/pipelines.yaml lists the same four; they
# take no extra overrides: each already names its dataset)
"$PY" -m lcdzoo -m +experiment=pipelines dataset=nordland +method=thumbnail_seqslam,netvlad_seqslam
"$PY" -m lcdzoo -m +experiment=pipelines dataset=gardens_point +method=netvlad_seqslam,netvlad_geometric,netvlad_seqslam_geometric,dbow_orbslam
"$PY" -m lcdzoo -m +experiment=pipelines dataset=world +method=dbow_orbslam
"$PY" -m lcdzoo -m +experiment=pipelines dataset=world_day_night +method=thumbnail_seqslam,netvlad_seqslam,dbow_orbslam
"$PY" -m lcdzoo.leaderboard publish outputs/leaderboard outputs/appearance outputs/pipelines
