#!/usr/bin/env bash
# Steady-state instructions per frame of a cloudslice binary on a table1
# scene, counted by valgrind (cachegrind), which is repeatable on this
# noisy host: (runs 3 − runs 1) / 2 of `bench --threads 1 --algorithms
# fast`, so the warm-up's allocations and the scene's setup cancel out.
# valgrind cannot run AVX-512: on a host that has it, the default build
# (`-C target-cpu=native`, .cargo/config.toml) may use it, so count a
# binary built with RUSTFLAGS="-C target-cpu=x86-64-v3" there.
#
#   scripts/icount.sh BINARY [bench args...]
#   e.g. scripts/icount.sh target/release/cloudslice --levels 8
#        scripts/icount.sh target/release/cloudslice --levels 8 --set image.width=1920 --set image.height=1080
#
# With BRANCHES=1 also the simulated mispredicted branches per frame
# (cachegrind's branch predictor model: conditional + indirect), the
# cost that instructions miss: slower (valgrind simulates every branch),
# still repeatable. The model is not this CPU's predictor (BENCHMARKS.md
# "Session 7": two rewrites that cut simulated mispredicts were slower):
# it says where branches are, never whether a change pays.
#
# Instructions no longer track wall time closely (BENCHMARKS.md
# "Session 4"); for cache misses add `--cache-sim=yes` by hand.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=$1; shift
sim=no; [ "${BRANCHES:-0}" = 1 ] && sim=yes
# "instructions mispredicts" of one run.
one() {
  valgrind --tool=cachegrind --cache-sim=no --branch-sim=$sim --cachegrind-out-file=/dev/null \
    "$bin" bench configs/table1.yaml "$@" --threads 1 --algorithms fast 2>&1 |
    awk '{gsub(",", "")} /I *refs/ {i = $NF} /Mispredicts:/ {m = $3} END {print i, m + 0}'
}
read -r ia ma <<<"$(one "$@" --runs 1)"
read -r ib mb <<<"$(one "$@" --runs 3)"
echo "$(( (ib - ia) / 2000000 )) M instructions per frame"
[ "$sim" = yes ] && echo "$(( (mb - ma) / 2000 )) k mispredicted branches per frame"
exit 0
