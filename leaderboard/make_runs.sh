#!/usr/bin/env bash
# The runs behind the committed leaderboard, then `publish`. From the repository root:
#   bash leaderboard/make_runs.sh            # all three datasets
#   bash leaderboard/make_runs.sh gardens_point
# Every built-in descriptor with faiss_flat (dbow with inverted_file) on the default world, Nordland
# and Gardens Point, and every Faiss preset on each of them: with netvlad on Gardens Point, with
# thumbnail on world and Nordland. Why not netvlad everywhere: on this shared 2-core CPU one
# netvlad run over the world's 3918 frames takes 6.5 minutes (encode p50 95 ms at 224 px), so the
# five presets would take over half an hour per dataset; the presets re-encode every frame
# because runs share no descriptors. NetVLAD's input is resized to a long side of 224 px
# (Nordland's 64x32 frames: 128 px; at its default 640 px Gardens Point alone took 9 minutes);
# its fit (k-means, PCA on the training split) is cached and shared by a dataset's netvlad runs.
# Trained Faiss presets train on the dataset's training split (the default, index.train_on=training).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${LCDZOO_RUNS:-outputs/leaderboard}
if [ $# -gt 0 ]; then DATASETS=("$@"); else DATASETS=(world nordland gardens_point); fi

netvlad_size() {
    case "$1" in
        nordland) echo "descriptor.long_side=128" ;;
        *) echo "descriptor.long_side=224" ;;
    esac
}

preset_descriptor() {  # the descriptor the Faiss presets run with, see above
    case "$1" in
        gardens_point) echo netvlad ;;
        *) echo thumbnail ;;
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
    pd=$(preset_descriptor "$dataset")
    for index in faiss_ivf faiss_hnsw faiss_ivfpq faiss_sq8 faiss_factory; do
        if [ "$pd" = netvlad ]; then
            run "$dataset" netvlad "$index" "$nv" "${extra[@]}"
        else
            run "$dataset" "$pd" "$index" "${extra[@]}"
        fi
    done
done
"$PY" -m lcdzoo.leaderboard publish "$OUT"
