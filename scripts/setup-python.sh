#!/usr/bin/env bash
# Creates .venv with the Python peers the tests use (evo, rosbags, mcap-ros2-support, rclpy on
# Fast DDS, Cyclone DDS, h5py), and colcon with cargo-ament-build for scripts/colcon-check.sh.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
stamp=.venv/.requirements-installed
if [ ! -f "$stamp" ] || ! cmp -s tests/python/requirements.txt "$stamp"; then
  .venv/bin/pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
  cp tests/python/requirements.txt "$stamp"
fi
if [ ! -x .venv/bin/cargo-ament-build ]; then
  cargo install --quiet --locked cargo-ament-build --version 0.1.11 --root .venv
fi
.venv/bin/python -c "import evo, rosbags, mcap_ros2, rclpy, cyclonedds, h5py, colcon_ros_cargo" &&
  echo "python peers ready in .venv"
