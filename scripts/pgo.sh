#!/usr/bin/env bash
# Builds cloudslice with profile-guided optimisation (PGO) and prints the
# binary's path: target/pgo/use/release/cloudslice.
#
#   scripts/pgo.sh                  # build (about 5 minutes on 2 cores)
#   "$(scripts/pgo.sh | tail -1)" bench configs/table1.yaml --preset realtime
#
# 1. An instrumented build (`-C profile-generate`, target/pgo/gen) renders
#    the training set below, counting how often each branch goes which way
#    and each function is called.
# 2. llvm-profdata (rustup's llvm-tools, the one that matches rustc's LLVM;
#    installed here if missing) merges the counts.
# 3. The release build again with `-C profile-use` (target/pgo/use): LLVM
#    lays the hot paths out straight, inlines by the counts and keeps the
#    cold code apart.
#
# The training set is `bench --preset realtime` (every scene of issue 4,
# both renderers, with and without occlusion), `bench` on the table1
# levels 6, 8 and 10 at one and two threads, and five frames of the
# default flight with the eye inside leaves: the workload the real-time
# figures measure, as PGO is meant to be trained (without level 10 in the
# second, level 10 exact read 1.02-1.04x the plain build's time; with it,
# even). The images are the same bit for bit as a plain release build's
# (PGO changes code layout, inlining and branch order, never
# floating-point semantics; this script checks it on the table1 frames at
# levels 6, 8 and 10 and the default flight's frame at 3.7 s against
# target/release's); `cloudslice bench` names
# the build it measured in its first line ("profile guidance
# profile-guided") and in the JSON's `profile`. BENCHMARKS.md "Session 24"
# measures it against the plain build.
set -euo pipefail
cd "$(dirname "$0")/.."

sysroot=$(rustc --print sysroot)
host=$(rustc -vV | sed -n 's/^host: //p')
# LLVM_PROFDATA may name another llvm-profdata of rustc's LLVM version
# (`rustc -vV` says which) where rustup cannot fetch its component.
profdata=${LLVM_PROFDATA:-"$sysroot/lib/rustlib/$host/bin/llvm-profdata"}
if [ ! -x "$profdata" ]; then
  echo "installing rustup's llvm-tools (llvm-profdata)" >&2
  rustup component add llvm-tools >&2
fi

# RUSTFLAGS replaces .cargo/config.toml's flags: the same target CPU here.
flags=()
[ "$(uname -m)" = x86_64 ] && flags+=(-C target-cpu=native)
data="$PWD/target/pgo/data"
rm -rf "$data"
mkdir -p "$data"

echo "1/3 instrumented build" >&2
RUSTFLAGS="${flags[*]} -Cprofile-generate=$data" CARGO_TARGET_DIR=target/pgo/gen \
  cargo build --release --quiet
gen=target/pgo/gen/release/cloudslice

echo "2/3 training runs" >&2
"$gen" bench configs/table1.yaml --preset realtime --runs 2 >/dev/null 2>&1
"$gen" bench configs/table1.yaml --levels 6,8,10 --threads 1,2 --algorithms fast --runs 3 \
  >/dev/null 2>&1
# The default flight's frames with the eye inside leaves (3.7 s on), which
# run a build of the band loop of their own (crates/cloudslice-render/src/fast/eye.rs): untrained,
# PGO would lay it out as cold code.
# (Its timing files go beside the counts, not among them: llvm-profdata
# reads every file of "$data".)
flight="$PWD/target/pgo/flight"
rm -rf "$flight"
"$gen" render --frames 110-114 --set output.dir="$flight" --set output.exr=false \
  --set output.video=null --set output.png=false >/dev/null 2>&1
rm -rf "$flight"
"$profdata" merge -o "$data/merged.profdata" "$data"

echo "3/3 profile-guided build" >&2
RUSTFLAGS="${flags[*]} -Cprofile-use=$data/merged.profdata" CARGO_TARGET_DIR=target/pgo/use \
  cargo build --release --quiet
pgo=target/pgo/use/release/cloudslice

# The same pixels as the plain release build: the two EXR files of each
# frame may differ only in the 4 bytes of the `renderTimeMs` attribute (an
# f32; every other byte, the compressed pixels included, is the same).
cargo build --release --quiet
check=$(mktemp -d)
trap 'rm -rf "$check"' EXIT
# same_frame WHAT FRAME-ARGS...: the two builds' frames, compared so.
same_frame() {
  local what=$1
  shift
  "$pgo" frame "$@" -o "$check/pgo.exr" 2>/dev/null
  target/release/cloudslice frame "$@" -o "$check/plain.exr" 2>/dev/null
  differ=$({ cmp -l "$check/pgo.exr" "$check/plain.exr" || true; } | wc -l)
  if [ "$(stat -c %s "$check/pgo.exr")" != "$(stat -c %s "$check/plain.exr")" ] || [ "$differ" -gt 4 ]; then
    echo "$what: the profile-guided build's frame differs from the plain build's" >&2
    exit 1
  fi
}
for level in 6 8 10; do
  same_frame "level $level" configs/table1.yaml --set cloud.levels=$level
done
same_frame "the default flight at 3.7 s (the eye inside leaves)" --time 3.7
echo "$pgo"
