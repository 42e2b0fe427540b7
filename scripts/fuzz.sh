#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser of untrusted input (cargo-fuzz, libFuzzer: fuzz/).
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`); CI does not run it.
#
#   bash scripts/fuzz.sh                  rerun every kept crash (tests/fuzz-regressions/) and
#                                         each target's corpus through its target: no crash
#   bash scripts/fuzz.sh run TARGET RUNS  fuzz TARGET for RUNS executions (one job), seeded from
#                                         fuzz/seeds.py; prints libFuzzer's count at the end
#   bash scripts/fuzz.sh list             the targets
#
# Corpora grow in fuzz/corpus/TARGET and crashes land in fuzz/artifacts/TARGET (both ignored
# by git); copy a crash into tests/fuzz-regressions/TARGET/ with its fix, where the fast tier
# (tests/offline/fuzz.rs) reruns it on stable.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "error: needs the nightly toolchain and cargo-fuzz (rustup toolchain install nightly; cargo install cargo-fuzz)" >&2
  exit 1
fi
targets=$(cd fuzz && cargo +nightly fuzz list)
seed() { # seed corpora once, from real recordings (needs .venv: bash scripts/setup-python.sh)
  if [ ! -d fuzz/corpus ]; then
    .venv/bin/python fuzz/seeds.py fuzz/corpus
  fi
}
case "${1:-rerun}" in
  list) echo "$targets" ;;
  run)
    target=${2:?TARGET}
    runs=${3:?RUNS}
    seed
    mkdir -p "fuzz/corpus/$target"
    # -max_len: the largest seed (a RoNIN HDF5 file is about 190 KB); -timeout per input.
    (cd fuzz && cargo +nightly fuzz run -O "$target" "corpus/$target" -- \
      -runs="$runs" -max_len=262144 -timeout=10 -rss_limit_mb=4096 -print_final_stats=1)
    ;;
  rerun)
    seed
    for target in $targets; do
      inputs=("corpus/$target")
      [ -d "tests/fuzz-regressions/$target" ] && inputs+=("../tests/fuzz-regressions/$target")
      echo "== $target"
      (cd fuzz && cargo +nightly fuzz run -O "$target" "${inputs[@]}" -- -runs=0 -max_len=262144)
    done
    ;;
  *) echo "usage: $0 [rerun | run TARGET RUNS | list]" >&2; exit 2 ;;
esac
