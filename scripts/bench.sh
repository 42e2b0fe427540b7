#!/usr/bin/env bash
# Every benchmark, in release builds, written to benches/results-CLASS.md (CLASS: the CPU's
# kernel class, avx512-bf16, avx512, avx2 or portable) with the machine it ran on:
# the networks at 1 and 2 threads (our engine and burn-flex; with --compare, PyTorch CPU and
# ONNX Runtime beside them in the same run), a training step, replay end to end (windows/s, real-time factor,
# peak RSS on a 2-minute and a 1-hour bag) and the node's IMU-in to odometry-out latency.
#
#   bash scripts/bench.sh [--compare] [--quick]
#
# --compare installs PyTorch 2.15 and ONNX Runtime into .bench-venv first (PyPI's torch is the
# CUDA build: about 5.5 GB, CPU is what it runs on here). --quick: fewer runs, no 1-hour bag.
# The first release build of burn takes 10-15 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
compare=0
quick=()
for a in "$@"; do
  case "$a" in
    --compare) compare=1 ;;
    --quick) quick=(--quick) ;;
    *) echo "usage: bash scripts/bench.sh [--compare] [--quick]" >&2; exit 2 ;;
  esac
done
if [ "$compare" = 1 ]; then
  [ -x .bench-venv/bin/python ] || python3 -m venv .bench-venv
  stamp=.bench-venv/.requirements-installed
  if [ ! -f "$stamp" ] || ! cmp -s benches/reference-requirements.txt "$stamp"; then
    .bench-venv/bin/pip install --quiet --disable-pip-version-check -r benches/reference-requirements.txt
    cp benches/reference-requirements.txt "$stamp"
  fi
fi
cargo bench --bench networks --bench replay --bench node_latency --no-run
flags=$(grep -m1 '^flags' /proc/cpuinfo || true)
has() { [[ " $flags " == *" $1 "* ]]; }
if has avx512_bf16; then class=avx512-bf16
elif has avx512f; then class=avx512
elif has avx2; then class=avx2
else class=portable; fi
features=$(for f in avx2 fma f16c avx512f avx512_bf16; do if has "$f"; then printf '%s ' "$f"; fi; done)
features=${features% }
out=benches/results-$class.md
{
  echo "# Benchmarks"
  echo
  echo "Machine: $(lscpu | sed -n 's/^Model name: *//p') (${features:-no AVX2}), $(nproc) cores, $(free -g | awk '/^Mem/ {print $2}') GiB;" \
    "$(rustc --version | cut -d' ' -f1-2); measured $(date -u +%F) with \`bash scripts/bench.sh $*\`."
  echo
  for threads in 1 2; do
    RAYON_NUM_THREADS=$threads MATMUL_NUM_THREADS=$threads cargo bench -q --bench networks -- "${quick[@]}"
    if [ "$compare" = 1 ]; then
      limit=$(RAYON_NUM_THREADS=$threads cargo bench -q --bench networks -- limit)
      .bench-venv/bin/python benches/reference.py --threads "$threads" --limit "$limit" "${quick[@]}"
    fi
    echo
  done
  # A training step at 2 threads, the figure the training goal is stated in.
  RAYON_NUM_THREADS=2 MATMUL_NUM_THREADS=2 cargo bench -q --bench networks -- train "${quick[@]}"
  if [ "$compare" = 1 ]; then
    .bench-venv/bin/python benches/reference.py --threads 2 --train "${quick[@]}"
  fi
  echo
  cargo bench -q --bench replay -- "${quick[@]}"
  echo
  cargo bench -q --bench node_latency
} | tee "$out.partial"
mv "$out.partial" "$out"
echo "wrote $out"
