#!/usr/bin/env bash
# The real-frame evaluation of a model beside the classical peers and the dense refinement:
# TUM fr1/rpy frames 262-361 (held out of training; sliding pairs 1, 2 and 4 frames apart)
# and the SUN3D fragment (sliding pairs 10, 20 and 30 apart), at 256x256, each with
#   ours, ours + refine, identity + refine, SIFT + RANSAC + refine,
# and the peers' rows (identity, SIFT + RANSAC, FPFH + RANSAC + ICP, Open3D RGB-D odometry)
# merged into the tables. Writes out/eval/real/<model>/<set>/ (summary.md, summary.json,
# pairs.json) and prints every table.
#
#   data-scripts/eval/real-dev.sh RPY_DIR MODEL NAME [--model-only]
#
# --model-only skips the identity and SIFT + RANSAC refinements (they do not depend on the
# model) and merges those of an earlier run of NAME=ours-real when present.
#
# RPY_DIR: the fr1/rpy directory (the optional data set `tum-fr1-rpy`); MODEL: `default`, a
# run, checkpoint or model directory; NAME: the row and directory name. The peers run first
# when their summaries are missing (data-scripts/peers/run.sh sets up its own environment).
set -euo pipefail
cd "$(dirname "$0")/../.."
rpy="$1"; model="$2"; name="$3"; model_only="${4:-}"
sun3d=data/samples/sun3d-office-fragment
mkdir -p out/pairs
for gap in 1 2 4; do
    list="out/pairs/rpy-val-sl$gap.txt"
    [[ -f "$list" ]] || for ((i = 262; i + gap <= 361; i++)); do
        echo "tum-fr1-rpy $i $((i + gap))"
    done > "$list"
    peers="out/peers/rpy-val-sl$gap-256"
    [[ -f "$peers/summary.json" ]] ||
        data-scripts/peers/run.sh "$rpy" --out "$peers" --size 256 --pairs "$list"
done
for gap in 10 20 30; do
    peers="out/peers/sun3d-sl$gap-256"
    [[ -f "$peers/summary.json" ]] ||
        data-scripts/peers/run.sh "$sun3d" --out "$peers" --size 256 --gap "$gap" --sliding
done

eval_set() { # SET DATASET PEERS PAIR-ARGS...
    local set="$1" dataset="$2" peers="$3"; shift 3
    local out="out/eval/real/$name/$set"
    local common=(--dataset "$dataset" --checkpoint "$model" --size 256 --device cpu "$@")
    local seeded="$out"
    if [[ "$model_only" == --model-only ]]; then
        seeded="out/eval/real/ours-real/$set"
    else
        cargo xtask eval "${common[@]}" --poses-from identity --refine --out "$out/identity-refine"
        cargo xtask eval "${common[@]}" --poses-from "$peers/pairs.json" --peer-method sift_ransac \
            --refine --name "SIFT + RANSAC + refine" --out "$out/sift-refine"
    fi
    cargo xtask eval "${common[@]}" --name "$name + refine" --refine --out "$out/ours-refine"
    # Last, so that its table holds every row: ours, the identity, the peers, the refinements.
    local extra=()
    for d in "$seeded/identity-refine" "$seeded/sift-refine"; do
        [[ -f "$d/summary.json" ]] && extra+=("$d")
    done
    cargo xtask eval "${common[@]}" --name "$name" --out "$out/all" --peers "$peers" \
        "$out/ours-refine" "${extra[@]}" > /dev/null
    echo "## $set"; cat "$out/all/summary.md"
}
for gap in 1 2 4; do
    eval_set "rpy-val-sl$gap" "$rpy" "out/peers/rpy-val-sl$gap-256" --pairs "out/pairs/rpy-val-sl$gap.txt"
done
for gap in 10 20 30; do
    eval_set "sun3d-sl$gap" "$sun3d" "out/peers/sun3d-sl$gap-256" --gap "$gap" --sliding
done
