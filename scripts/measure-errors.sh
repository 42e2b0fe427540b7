#!/usr/bin/env bash
# Measures every built-in method's error model into models/velocity-error.json: the window
# velocity error and the position drift of each method, and the orientation's yaw drift, on both
# validation sets together (Tyrex's mocap room and ILC's mall walks, each kind of ground truth
# weighing the same in the drift fit). The covariances the odometry publishes are made from it
# (docs/node.md, "Odometry covariance"); rebuild after it changes, since the file is part of the
# build.
#
#   bash scripts/measure-errors.sh [OUT]     (default models/velocity-error.json)
#
# About 19 min on 2 threads of a 2-core AVX2 machine. Needs ../shared/data and a release build.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-models/velocity-error.json}
both=runs/val-both
mkdir -p "$both"
ln -sfn "$PWD/../shared/data/tyrex/val" "$both/tyrex"
ln -sfn "$PWD/../shared/data/ilc/val" "$both/ilc"
cargo build --release --locked
target/release/inertial_odometry eval "$both" \
    --method zero,pdr,ronin-resnet,res2net-cbam,ronin-lstm,ronin-tcn,ionet \
    --velocity-error "$out"
