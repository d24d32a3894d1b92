#!/usr/bin/env bash
# The runs behind the committed leaderboard, then `publish`. From the repository root:
#   bash leaderboard/make_runs.sh            # all three datasets
#   bash leaderboard/make_runs.sh gardens_point
# Every built-in descriptor with faiss_flat (dbow with inverted_file) on the default world, Nordland
# and Gardens Point, and every Faiss preset with netvlad on each of them. NetVLAD runs at its
# default input size (long side 640 px, as in the main job) except on Nordland, whose 64x32 frames
# are resized to a long side of 128 px rather than upsampled tenfold. Its fit (k-means, PCA on
# the training split) is cached and shared by a dataset's netvlad runs; the presets re-encode
# every frame because runs share no descriptors. On this 2-core machine, idle, the whole script
# takes about 20 minutes. Trained Faiss presets train on the dataset's training split.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${LCDZOO_RUNS:-outputs/leaderboard}
if [ $# -gt 0 ]; then DATASETS=("$@"); else DATASETS=(world nordland gardens_point); fi

netvlad_size() {
    case "$1" in
        nordland) echo "descriptor.long_side=128" ;;
        *) echo "descriptor.long_side=640" ;;
    esac
}

run() {  # dataset descriptor index [overrides...]
    local dataset=$1 descriptor=$2 index=$3
    shift 3
    local dir="$OUT/$dataset/${descriptor}_${index}"
    if [ -f "$dir/metrics.json" ]; then echo "done already: $dir"; return; fi
    echo "== $descriptor + $index on $dataset"
    local start=$SECONDS
    "$PY" -m lcdzoo "descriptor=$descriptor" "index=$index" "dataset=$dataset" eval.progress=false "$@" \
        "hydra.run.dir=$dir" 2>&1 | grep -v "faiss.loader\|^ModuleNotFoundError" || true
    if [ -f "$dir/metrics.json" ]; then echo "   $((SECONDS - start)) s"; else echo "FAILED: $dir" >&2; fi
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
