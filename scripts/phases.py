#!/usr/bin/env python3
"""Time profile of the fast renderer's band function by inlined phase.

This VM has no hardware counters, but `perf record -e cpu-clock` samples
by time. Everything hot is inlined into one function (`render_band_v3`),
so a flat profile says nothing; this maps every sampled address through
`addr2line -i` to its chain of inlined functions and sums the samples by
the innermost DEPTH frames below `render_band_body` (or, with --inside F,
by source line inside the inlined function F).

    perf record -e cpu-clock -F 20000 -o /tmp/p.data \\
        target/release/cloudslice bench configs/table1.yaml --levels 6 \\
        --threads 1 --algorithms fast --runs 150
    scripts/phases.py /tmp/p.data target/release/cloudslice            # by phase
    scripts/phases.py /tmp/p.data target/release/cloudslice 6          # deeper
    scripts/phases.py /tmp/p.data target/release/cloudslice --inside insert
"""
import collections
import os
import re
import subprocess
import sys

# A frame with the eye inside leaves runs `render_band_v3_eye` instead
# (crates/cloudslice-render/src/fast/eye.rs): PHASES_SYMBOL=cloudslice_render::fast::render_band_v3_eye.
SYMBOL = os.environ.get("PHASES_SYMBOL", "cloudslice_render::fast::render_band_v3")


def samples(data):
    """(percent, address) of every sampled instruction of SYMBOL."""
    out = subprocess.run(
        ["perf", "annotate", "-i", data, "--stdio", "-s", SYMBOL],
        capture_output=True, text=True, check=True).stdout
    rows = []
    for line in out.splitlines():
        m = re.match(r"^\s+([0-9]+\.[0-9]+)\s*:\s+([0-9a-f]+):", line)
        if m and float(m.group(1)) > 0:
            rows.append((float(m.group(1)), int(m.group(2), 16)))
    return rows


def inline_chains(binary, addresses):
    """Address -> [(function, file:line)], innermost first."""
    out = subprocess.run(
        ["addr2line", "-a", "-i", "-f", "-C", "-e", binary] + [hex(a) for a in addresses],
        capture_output=True, text=True, check=True).stdout.splitlines()
    chains, cur, i = {}, None, 0
    while i < len(out):
        line = out[i]
        if line.startswith("0x"):
            cur = int(line, 16)
            chains[cur] = []
            i += 1
            continue
        name = line.split("<")[0].split("::")[-1]
        where = out[i + 1].split("/")[-1] if i + 1 < len(out) else "?"
        chains[cur].append((name, where))
        i += 2
    return chains


def main():
    args = sys.argv[1:]
    if len(args) < 2:
        sys.exit(__doc__)
    data, binary = args[0], args[1]
    inside = args[3] if len(args) > 3 and args[2] == "--inside" else None
    depth = int(args[2]) if len(args) > 2 and inside is None else 3
    rows = samples(data)
    chains = inline_chains(binary, [a for _, a in rows])
    total = collections.Counter()
    for pct, addr in rows:
        chain = chains.get(addr, [])
        names = [n for n, _ in chain]
        if inside is not None:
            if inside in names:
                k = names.index(inside)
                inner = " > ".join(reversed(names[:k][-2:]))
                total[f"{chain[k][1]} {inner}"] += pct
        elif "render_band_body" in names:
            k = names.index("render_band_body")
            inner = names[:k][-depth:]
            total[" > ".join(reversed(inner)) if inner else "body " + chain[k][1]] += pct
        else:
            total["other " + (names[0] if names else "?")] += pct
    for key, pct in total.most_common(40):
        print(f"{pct:6.2f}  {key}")


if __name__ == "__main__":
    try:
        main()
    except BrokenPipeError:
        pass
