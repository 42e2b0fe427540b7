#!/usr/bin/env bash
# Leave-one-out validation: what transfers to a phone or carry mode no training run has seen.
# Trains NETWORK from random weights with one group of bags left out of training and validation
# (`train --exclude`), then scores it, beside PDR, on every bag of that group, train and val.
#
#   bash scripts/leave-one-out.sh NETWORK GROUP [TRAIN OPTIONS...]
#
#   GROUP: a Tyrex phone (Nexus5, iPhone4S, iPhone5) or carry mode (_Texting, _AR, ...): left
#          out of ../shared/data/tyrex, the run trains on the rest of it and is scored on that
#          group's bags; ilc (the OPPO phone, held flat): the run trains on all of Tyrex and is
#          scored on ../shared/data/ilc/val.
#   TRAIN OPTIONS: appended to the recipe, e.g. --augment-bounce 0.25,2; give the same ones to
#          a resumed run. EPOCHS (default 30) and RUN (the run folder's name, default
#          GROUP-NETWORK) come from the environment.
#
# The run lives in runs/leave-out/RUN and resumes from its checkpoint there; the scores are
# runs/leave-out/RUN/eval.json (and eval.txt), and for a Tyrex group the direction error, speed
# ratio and ATE per carry mode (carry-modes.md, scripts/carry-modes.py). The recipe is the
# shipped networks' first phase (Tyrex alone, docs/networks.md): the shipped RoNIN-ResNet's first
# run is this script's `ilc` group with EPOCHS=20 and its options, which two more runs continue
# (25 epochs on Tyrex, then the ILC legs, which triple an epoch's time), so read the figures as
# what the held-out group costs, not as the shipped weights' own.
set -euo pipefail
cd "$(dirname "$0")/.."
net=${1:?usage: bash scripts/leave-one-out.sh NETWORK GROUP [TRAIN OPTIONS...]}
group=${2:?usage: bash scripts/leave-one-out.sh NETWORK GROUP [TRAIN OPTIONS...]}
shift 2
out=runs/leave-out/${RUN:-$group-$net}
held=$out/held-out
data=../shared/data
if [ "$group" = ilc ]; then
  args=()
  scored=$data/ilc/val
else
  args=(--exclude "$group")
  rm -rf "$held" && mkdir -p "$held"
  for bag in "$data"/tyrex/{train,val}/*"$group"*; do
    ln -s "$(realpath "$bag")" "$held/"
  done
  [ -n "$(ls "$held")" ] || { echo "no Tyrex bag matches $group" >&2; exit 2; }
  scored=$held
fi
resume=()
[ -f "$out/checkpoint.json" ] && resume=(--resume)
cargo build --release --locked
bin=target/release/inertial_odometry
RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-2} "$bin" train --network "$net" --out "$out" \
  --augment-tilt 3 --augment-clip 0.3 --epoch-windows 6400 --val-stride 40 --seed 41 \
  --epochs "${EPOCHS:-30}" "${args[@]}" "$@" "${resume[@]}"
"$bin" eval "$scored" --method "pdr,$net@$out/$net.bpk" --json "$out/eval.json" |
  tee "$out/eval.txt"
if [ "$group" != ilc ]; then
  python3 scripts/carry-modes.py "$out/eval.json" | tee "$out/carry-modes.md"
fi
