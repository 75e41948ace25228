#!/usr/bin/env bash
# Interleaved wall-time A/B of two cloudslice binaries on the real-time
# scenes (BENCHMARKS.md "Session 4"): per scene, ROUNDS rounds of (A, B),
# each `bench --runs 5` (median of 5 after a warm-up); prints each binary's
# median of its round medians, B/A, the median of the rounds' own B/A
# (robust to the host drifting during the run), and every round as ms@probe (the
# bench's host speed probe just before it, G additions/s). On this shared host
# single runs swing ±20% within minutes, so only interleaved runs compare
# binaries; a binary against itself reads 0.86–1.12 when the host is busy.
#
#   scripts/ab.sh A B [ROUNDS] [SCENE...]
#   scenes: l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t (default: all), l6_1t hd_1t
#
# To compare a build option of one binary, wrap it, e.g.
#   printf '#!/bin/sh\nexec %s "$@" --isa baseline\n' "$PWD/target/release/cloudslice" > /tmp/base
set -euo pipefail
cd "$(dirname "$0")/.."
A=$1; B=$2; N=${3:-5}; shift 2; [ $# -gt 0 ] && shift
. scripts/scenes.sh
scenes=("$@"); [ ${#scenes[@]} -eq 0 ] && scenes=("${default_scenes[@]}")
# A round's median and the host speed probe read just before it.
run() { "$1" bench configs/table1.yaml --algorithms fast --runs 5 "${@:2}" 2>/dev/null | awk '$1 ~ /^[0-9]+$/ {print $6 "@" $NF}'; }
med() { printf '%s\n' "$@" | sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
for name in "${scenes[@]}"; do
  scene_args "$name" || exit 2
  ta=(); tb=()
  for _ in $(seq "$N"); do ta+=("$(run "$A" "${args[@]}")"); tb+=("$(run "$B" "${args[@]}")"); done
  ma=$(med "${ta[@]%@*}"); mb=$(med "${tb[@]%@*}")
  # Each round's B over its A, taken a few seconds apart: the host's
  # drift over the whole run cancels in each ratio.
  ratios=(); for i in "${!ta[@]}"; do ratios+=("$(awk -v a="${ta[i]%@*}" -v b="${tb[i]%@*}" 'BEGIN {printf "%.4f", b / a}')"); done
  echo "$name A=$ma B=$mb B/A=$(awk -v a="$ma" -v b="$mb" 'BEGIN {printf "%.3f", b / a}') median(B_i/A_i)=$(med "${ratios[@]}")  A:${ta[*]} B:${tb[*]}"
done
