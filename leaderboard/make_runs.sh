#!/usr/bin/env bash
# The runs behind the committed leaderboard, then `publish`. From the repository root:
#   bash leaderboard/make_runs.sh            # all three datasets
#   bash leaderboard/make_runs.sh gardens_point
# Every built-in descriptor with faiss_flat (dbow with inverted_file), and every Faiss preset with
# netvlad, on the default world, Nordland and Gardens Point. NetVLAD's input size is set per
# dataset (world: its native 416 px; Nordland's 64x32 frames: upscaled to 128 px; Gardens Point:
# 320 px) so that the whole set runs in about 25 minutes on a 2-core CPU; the fitted NetVLAD
# (k-means, PCA on the training split) is cached and shared by a dataset's netvlad runs.
# Trained Faiss presets train on the dataset's training split (the default, index.train_on=training).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${LCDZOO_RUNS:-outputs/leaderboard}
if [ $# -gt 0 ]; then DATASETS=("$@"); else DATASETS=(world nordland gardens_point); fi

netvlad_size() {
    case "$1" in
        world) echo "descriptor.long_side=416" ;;
        nordland) echo "descriptor.long_side=128" ;;
        gardens_point) echo "descriptor.long_side=320" ;;
    esac
}

run() {  # dataset descriptor index [overrides...]
    local dataset=$1 descriptor=$2 index=$3
    shift 3
    local dir="$OUT/$dataset/${descriptor}_${index}"
    if [ -f "$dir/metrics.json" ]; then echo "done already: $dir"; return; fi
    echo "== $descriptor + $index on $dataset"
    "$PY" -m lcdzoo "descriptor=$descriptor" "index=$index" "dataset=$dataset" eval.progress=false "$@" \
        "hydra.run.dir=$dir" | grep -v "faiss.loader\|^ModuleNotFoundError" || true
    test -f "$dir/metrics.json"
}

for dataset in "${DATASETS[@]}"; do
    extra=()
    [ "$dataset" = world ] && extra=(dataset.progress=false)
    nv=$(netvlad_size "$dataset")
    run "$dataset" thumbnail faiss_flat "${extra[@]}"
    run "$dataset" dbow inverted_file "${extra[@]}"
    run "$dataset" netvlad faiss_flat "$nv" "${extra[@]}"
    for index in faiss_ivf faiss_hnsw faiss_ivfpq faiss_sq8 faiss_factory; do
        run "$dataset" netvlad "$index" "$nv" "${extra[@]}"
    done
done
"$PY" -m lcdzoo.leaderboard publish "$OUT"
