#!/usr/bin/env python3
"""Interleaved A/B of two cloudslice binaries by their fastest frames.

On this shared host the noise only ever adds time, and it comes in bursts
of seconds: so each round is one short `bench --runs RUNS` of A and one of
B (their order alternating round by round), and the binaries are compared
by the fastest frame over all rounds (`min`), by the median over rounds of
each round's fastest frame (`medmin`) and by the median of the rounds'
medians. A binary against itself read 0.94–1.01 over 6 rounds on a busy
host; use 30–40 rounds (BENCHMARKS.md "Session 21"). Scenes as
scripts/ab.sh (scripts/scenes.sh).

    scripts/abmin.py A B [ROUNDS [RUNS [SCENE...]]]
    e.g. scripts/abmin.py /tmp/base target/release/cloudslice 40 5 l6_2t l8_1t
"""
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def scene_args(name):
    """The bench arguments of a scene, from scripts/scenes.sh."""
    out = subprocess.run(
        ["bash", "-c", '. scripts/scenes.sh && scene_args "$1" && printf "%s\\n" "${args[@]}"', "-", name],
        cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(out.stderr.strip() or f"unknown scene {name}")
    return out.stdout.split("\n")[:-1]


def run(binary, args, runs, json_path):
    """(fastest, median) frame ms of one bench run."""
    subprocess.run(
        [binary, "bench", os.path.join(ROOT, "configs/table1.yaml"), "--algorithms", "fast",
         "--runs", str(runs), "--json", json_path] + args,
        capture_output=True, check=True)
    row = json.load(open(json_path))[0]
    return row["min_ms"], row["median_ms"]


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    a, b = sys.argv[1], sys.argv[2]
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 30
    runs = int(sys.argv[4]) if len(sys.argv) > 4 else 5
    scenes = sys.argv[5:] or ["l6_2t", "l8_2t", "l8_1t", "l10_2t", "lod_2t", "hd_2t"]
    with tempfile.TemporaryDirectory() as tmp:
        json_path = os.path.join(tmp, "bench.json")
        for name in scenes:
            args = scene_args(name)
            # Per binary (0: A, 1: B), by index: A and B may be one path.
            mins, medians = ([], []), ([], [])
            for i in range(rounds):
                for k in (0, 1) if i % 2 == 0 else (1, 0):
                    fastest, median = run((a, b)[k], args, runs, json_path)
                    mins[k].append(fastest)
                    medians[k].append(median)
            ma, mb = min(mins[0]), min(mins[1])
            qa, qb = statistics.median(mins[0]), statistics.median(mins[1])
            da, db = statistics.median(medians[0]), statistics.median(medians[1])
            print(f"{name:7s} min A={ma:.3f} B={mb:.3f} B/A={mb / ma:.4f} | "
                  f"medmin A={qa:.3f} B={qb:.3f} B/A={qb / qa:.4f} | "
                  f"median of medians B/A={db / da:.4f}", flush=True)


if __name__ == "__main__":
    main()
