#!/usr/bin/env bash
# The whole test suite: installs the Python peers the tests compare against, then runs every
# Rust test (unit, integration on ../shared/data, and the Python-peer checks).
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
bash scripts/setup-python.sh
cargo test --locked "$@"
echo "test suite took $(( $(date +%s) - start )) s"
