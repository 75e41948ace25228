#!/usr/bin/env bash
# Steady-state instructions per frame of a cloudslice binary on a table1
# scene, counted by valgrind (cachegrind), which is repeatable on this
# noisy host: (runs 3 − runs 1) / 2 of `bench --threads 1 --algorithms
# fast`, so the warm-up's allocations and the scene's setup cancel out.
# valgrind cannot run AVX-512; the binary uses at most AVX2.
#
#   scripts/icount.sh BINARY [bench args...]
#   e.g. scripts/icount.sh target/release/cloudslice --levels 8
#        scripts/icount.sh target/release/cloudslice --levels 8 --set image.width=1920 --set image.height=1080
#
# Instructions no longer track wall time closely (BENCHMARKS.md
# "Session 4"); for stalls add `--cache-sim=yes --branch-sim=yes` by hand.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=$1; shift
one() {
  valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null \
    "$bin" bench configs/table1.yaml "$@" --threads 1 --algorithms fast 2>&1 |
    awk '/I *refs/ {gsub(",", "", $NF); print $NF}'
}
a=$(one "$@" --runs 1)
b=$(one "$@" --runs 3)
echo "$(( (b - a) / 2000000 )) M instructions per frame"
