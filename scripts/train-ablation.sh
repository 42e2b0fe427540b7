#!/usr/bin/env bash
# The CBAM placement ablation, the paper's Table I: the paper network trained from random weights
# with its first CBAM at p1, p2, p3 or p4, one declared budget and seed for all four, smaller
# than the shipped network's (which a 2-core machine cannot repeat four times beside other
# runs): 20 epochs x 6,400 windows of tyrex/train with the shipped recipe's augmentations (tilt
# 3, clip 0.3), lr 1e-3 cut by the plateau schedule after 5 epochs without a better val loss,
# seed 21. Two placements side by side at RAYON_NUM_THREADS=1 take 71-73 min each (2026-12-21,
# 2-core AMD EPYC, AVX2, no AVX-512 or BF16; burn-flex trains under 2x faster on 2 threads than
# on 1, so the default 2 threads suits one run alone). Its checkpoints (~290 MB) stay in runs/ablation/P, outside git; run the script again
# on the same machine to resume. Finished, the run's best weights are scored with `eval` defaults
# on both val sets, and its log and the two eval JSONs go to models/ablation/ (committed): the
# figures of Table I. Only the best placement's weights would ship (as models/res2net-cbam.bpk,
# after an ILC-legs fine-tune).
#
#   bash scripts/train-ablation.sh P           P: p1, p2, p3 or p4
set -euo pipefail
cd "$(dirname "$0")/.."
p=${1:-}
case "$p" in
  p1 | p2 | p3 | p4) ;;
  *) echo "usage: bash scripts/train-ablation.sh p1|p2|p3|p4" >&2; exit 2 ;;
esac
out=runs/ablation/$p
resume=()
[ -f "$out/checkpoint.json" ] && resume=(--resume)
cargo build --release --locked
bin=target/release/inertial_odometry
threads=${RAYON_NUM_THREADS:-2}
RAYON_NUM_THREADS=$threads "$bin" train --network res2net-cbam --cbam "$p" --seed 21 --epochs 20 \
  --patience 5 --augment-tilt 3 --augment-clip 0.3 --epoch-windows 6400 --val-stride 40 \
  --out "$out" "${resume[@]}" || {
  # Ctrl-C stops train with a checkpoint and exit 130: an unfinished run is not scored.
  rc=$?
  echo "$p: stopped before epoch 20; run this again to resume it" >&2
  exit $rc
}
mkdir -p models/ablation
cp "$out/train.log" "models/ablation/$p.train.log"
cp "$out/res2net-cbam.json" "models/ablation/$p.json"
for set in tyrex ilc; do
  RAYON_NUM_THREADS=$threads "$bin" eval "../shared/data/$set/val" \
    --method "res2net-cbam@$out/res2net-cbam.bpk" --json "models/ablation/$p.$set.json"
done
