#!/usr/bin/env bash
# Full tier (scripts/test.sh runs it after the cargo suite): the package as a ROS 2 user builds
# it. This checkout goes into a temporary colcon workspace's src/, `colcon build` installs it,
# and the installed node, found as `ros2 run` finds it and started from another directory,
# publishes /odom to an rclpy peer and loads its weights from share/. The workspace's build
# folder is this checkout's target/, so colcon reuses the suite's release build (seconds, not a
# second full build). Loopback only, ROS_DOMAIN_ID 68.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
bash scripts/setup-python.sh >/dev/null
ws=$(mktemp -d)
node=
cleanup() {
  [ -n "$node" ] && kill "$node" 2>/dev/null || true
  rm -rf "$ws"
}
trap cleanup EXIT
mkdir -p "$ws/src" "$ws/build"
ln -s "$root" "$ws/src/inertial_odometry"
ln -s "${CARGO_TARGET_DIR:-$root/target}" "$ws/build/inertial_odometry"
export PATH="$root/.venv/bin:$PATH"
(cd "$ws" && colcon build --cargo-args --release --locked >"$ws/colcon.log" 2>&1) || {
  cat "$ws/colcon.log" >&2
  echo "colcon check: colcon build failed" >&2
  exit 1
}
prefix=$ws/install/inertial_odometry
for f in lib/inertial_odometry/inertial_odometry share/inertial_odometry/package.xml \
  share/inertial_odometry/params/inertial_odometry.yaml \
  share/inertial_odometry/models/ronin-resnet.bpk share/inertial_odometry/bags/demo/metadata.yaml \
  share/ament_index/resource_index/packages/inertial_odometry; do
  [ -e "$prefix/$f" ] || { echo "colcon check: $f not installed" >&2; exit 1; }
done
set +u
# shellcheck disable=SC1091
source "$ws/install/setup.bash"
set -u
# What `ros2 run inertial_odometry inertial_odometry` runs: the package's prefix from the ament
# index, then the executable in its lib/PACKAGE.
exe=$(python -c "
import os
from ament_index_python.packages import get_package_prefix
print(os.path.join(get_package_prefix('inertial_odometry'), 'lib', 'inertial_odometry', 'inertial_odometry'))")
bag=$(ls -d ../shared/data/tyrex/val/*/ | head -1)
export ROS_DOMAIN_ID=68 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST RMW_IMPLEMENTATION=rmw_fastrtps_cpp
cd "$ws"
"$exe" run --ros-args --params-file "$prefix/share/inertial_odometry/params/inertial_odometry.yaml" \
  2>"$ws/node.log" &
node=$!
python "$root/tests/python/ros_peer.py" --bag "$root/$bag" --seconds 5 --out "$ws/peer.json"
kill -TERM "$node"
wait "$node"
node=
python - "$ws/peer.json" "$ws/node.log" "$prefix" <<'PY'
import json, sys
seen, log, prefix = json.load(open(sys.argv[1])), open(sys.argv[2]).read(), sys.argv[3]
weights = f"{prefix}/share/inertial_odometry/models/ronin-resnet.bpk"
assert len(seen["odom"]) > 50, f"{len(seen['odom'])} odometry messages\n{log}"
assert weights in log, f"weights not loaded from {weights}:\n{log}"
print(f"colcon check: installed node published {len(seen['odom'])} odometry messages, weights from share/")
PY
