#!/usr/bin/env bash
# A change under trial measured in one process (BENCHMARKS.md "Session
# 11"): per scene, `bench --trial-pairs PAIRS` renders PAIRS pairs of
# frames with `fast::TRIAL` off and on (ABBA) and prints both medians and
# the median of the pairs' on/off ratios. Frame by frame, the shared
# host's drift cancels: A/A runs (nothing reading the switch) read
# 0.996–1.004 at 200 pairs (±1% at 40), where interleaved runs of two
# binaries (scripts/ab.sh) swing ±5%. Code layout is the same for both halves; a change that moves
# code (inlining, register pressure) is still for scripts/ab.sh to judge, and
# so is one that changes memory layout from frame to frame: alternating band
# widths read 0.985 here and 0.993 as interleaved processes (session 18).
#
#   scripts/trial.sh BINARY [PAIRS] [SCENE...]
#   scenes as scripts/ab.sh: l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t (default: all), l6_1t hd_1t
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=$1; PAIRS=${2:-100}; shift; [ $# -gt 0 ] && shift
. scripts/scenes.sh
scenes=("$@"); [ ${#scenes[@]} -eq 0 ] && scenes=("${default_scenes[@]}")
for name in "${scenes[@]}"; do
  scene_args "$name" || exit 2
  printf '%-7s ' "$name"
  "$BIN" bench configs/table1.yaml --algorithms fast --runs 1 --trial-pairs "$PAIRS" "${args[@]}" 2>&1 >/dev/null | grep '^trial' | sed 's/^trial //'
done
