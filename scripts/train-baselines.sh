#!/usr/bin/env bash
# Two of the paper's Table II baselines, RoNIN-TCN and IONet, trained as the shipped RoNIN-LSTM
# was, in runs that outlast the machine they run on: each run lives in models/training/RUN, and
# this script resumes it from the checkpoint there when there is one. Ctrl-C (or SIGINT) stops it
# with a checkpoint; commit the run folder (its epochs/ stay out of git) and a later run of the
# script, on any machine, goes on from it.
#
#   bash scripts/train-baselines.sh RUN        RUN: ronin-tcn, ionet (from random weights, 59
#                                              epochs), ronin-tcn-legs, ionet-legs (then the
#                                              ILC-legs fine-tune from the first run's best)
#
# One thread a run (two runs fit the 2-core machines side by side; RAYON_NUM_THREADS=2 for a run
# alone). The log is models/training/RUN/train.log; the best weights are written to
# models/training/RUN/NETWORK.bpk, and a legs run's ship by a copy into models/ (docs/networks.md;
# the committed legs runs keep no copy: their best weights are models/NETWORK.bpk).
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:-}
recipe=(--augment-tilt 3 --augment-clip 0.3 --epoch-windows 6400 --val-stride 40 --keep-epochs
  --adam-epsilon 1e-8)
case "$run" in
  ronin-tcn | ionet) net=$run; args=(--seed 8 --epochs 59) ;;
  ronin-tcn-legs | ionet-legs)
    net=${run%-legs}
    args=(--init "models/training/$net/$net.bpk" --waypoint-train-dir ../shared/data/ilc/train
      --waypoint-val-dir ../shared/data/ilc/val --lr 1e-4 --epochs 12 --patience 3 --seed 9) ;;
  *) echo "usage: bash scripts/train-baselines.sh ronin-tcn|ionet|ronin-tcn-legs|ionet-legs" >&2; exit 2 ;;
esac
args=(--network "$net" "${args[@]}")
[ "$net" = ionet ] && args+=(--heading-weight 1 --canonical-yaw)
out=models/training/$run
resume=()
[ -f "$out/checkpoint.json" ] && resume=(--resume)
cargo build --release --locked
RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1} exec target/release/inertial_odometry train \
  "${args[@]}" "${recipe[@]}" --out "$out" "${resume[@]}"
