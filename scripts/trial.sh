#!/usr/bin/env bash
# A change under trial measured in one process (BENCHMARKS.md "Session
# 11"): per scene, `bench --trial-pairs PAIRS` renders PAIRS pairs of
# frames with `fast::TRIAL` off and on (ABBA) and prints both medians and
# the median of the pairs' on/off ratios. Frame by frame, the shared
# host's drift cancels: A/A runs (nothing reading the switch) read
# 0.996–1.004 at 200 pairs (±1% at 40), where interleaved runs of two
# binaries (scripts/ab.sh) swing ±5%. Code layout is the same for both halves; a change that moves
# code (inlining, register pressure) is still for scripts/ab.sh to judge.
#
#   scripts/trial.sh BINARY [PAIRS] [SCENE...]
#   scenes as scripts/ab.sh: l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t (default: all), l6_1t hd_1t
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=$1; PAIRS=${2:-100}; shift; [ $# -gt 0 ] && shift
scenes=("$@"); [ ${#scenes[@]} -eq 0 ] && scenes=(l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t)
for name in "${scenes[@]}"; do
  case $name in
    l6_2t) args=(--levels 6 --threads 2);;
    l8_2t) args=(--levels 8 --threads 2);;
    l8_1t) args=(--levels 8 --threads 1);;
    l6_1t) args=(--levels 6 --threads 1);;
    hd_1t) args=(--levels 8 --threads 1 --set image.width=1920 --set image.height=1080);;
    l10_2t) args=(--levels 10 --threads 2);;
    lod_2t) args=(--levels 10 --threads 2 --set render.lod_pixel_fraction=8);;
    hd_2t) args=(--levels 8 --threads 2 --set image.width=1920 --set image.height=1080);;
    *) echo "unknown scene $name" >&2; exit 2;;
  esac
  printf '%-7s ' "$name"
  "$BIN" bench configs/table1.yaml --algorithms fast --runs 1 --trial-pairs "$PAIRS" "${args[@]}" 2>&1 >/dev/null | grep '^trial' | sed 's/^trial //'
done
