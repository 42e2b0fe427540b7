#!/usr/bin/env bash
# The full test tier (what CI runs): installs the Python peers the tests compare against, then
# runs every test of the workspace, the ignored full-tier ones too (../shared/data, the Python
# peers, loopback DDS, soak and fuzz), then the colcon build of the package. `cargo test
# --release` is the fast tier: nothing outside the repository. Both build the release profile,
# which the README's first command built already.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
bash scripts/setup-python.sh
cargo test --release --locked --workspace "$@" -- --include-ignored
# The package as colcon builds and installs it (reuses the release build above).
bash scripts/colcon-check.sh
# The bf16 check runs on every CPU; say how it ran here.
if grep -qw avx512_bf16 /proc/cpuinfo 2>/dev/null; then
  echo "bf16 check (networks::bf16_products_keep_the_shipped_networks_output): bf16 products in hardware, and the emulation checked against them"
else
  echo "bf16 check (networks::bf16_products_keep_the_shipped_networks_output): bf16 products emulated (this CPU has no AVX512_BF16)"
fi
echo "test suite took $(( $(date +%s) - start )) s"
