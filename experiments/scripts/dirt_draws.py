#!/usr/bin/env python3
"""How much of a fleet's per-map ratio is its map's one draw of dirt.

Reads the fleet.json of `auditrl fleet --robots 1,N --share-only` runs whose
maps carry `:dirt-seed=M` (the same layouts, the dirt drawn again), groups
the missions by layout (the map name without its dirt seed), and prints, by
family, the time to 90 % recall of N robots over one robot's: its median,
how many (layout, draw) pairs are above LIMIT, how many layouts are above it
in some draw and in every draw, and how far one layout's ratio moves with
the dirt alone. Standard library only.

    python3 experiments/scripts/dirt_draws.py LIMIT runs/draws/d*/fleet.json
"""
import collections
import json
import re
import statistics as st
import sys


def main(limit, files):
    times = collections.defaultdict(dict)  # (map, robots) -> time to 90 %
    samples = collections.defaultdict(dict)
    for f in files:
        for r in json.load(open(f)):
            t = r["time_to_90"]
            times[r["map"]][r["robots"]] = t
            if t is not None:
                samples[r["map"]][r["robots"]] = sum(1 for at, _ in r["sample_times"] if at <= t)
    sizes = sorted({n for v in times.values() for n in v})
    one, n = sizes[0], sizes[-1]
    by_layout = collections.defaultdict(list)
    counts, no_walk = [], []
    for m, v in times.items():
        if v.get(one) and v.get(n):
            by_layout[re.sub(r":dirt-seed=\d+", "", m)].append(v[n] / v[one])
            counts.append(samples[m][n] / samples[m][one])
            # 5 s a sample and at least one 4 s move to the next, shared
            # evenly, no walk out: what the fleet's own samples cost at least.
            no_walk.append(samples[m][n] * 9.0 / n / v[one])
    by_family = collections.defaultdict(list)
    for layout in by_layout:
        by_family[re.sub(r":seed=\d+", "", layout)].append(layout)
    print(f"| family | layouts | draws | median {n} robots / 1 | pairs above {limit} "
          f"| layouts above in some draw | in every draw | one layout's range, median |")
    print("|---|---|---|---|---|---|---|---|")
    for fam, layouts in sorted(by_family.items()):
        rs = [r for l in layouts for r in by_layout[l]]
        some = sum(max(by_layout[l]) > limit for l in layouts)
        every = sum(min(by_layout[l]) > limit for l in layouts)
        spread = st.median(max(by_layout[l]) - min(by_layout[l]) for l in layouts)
        draws = len(rs) // len(layouts)
        print(f"| {fam} | {len(layouts)} | {draws} | {st.median(rs):.3f} "
              f"| {sum(r > limit for r in rs)} of {len(rs)} | {some} | {every} | {spread:.3f} |")
    rs = [r for v in by_layout.values() for r in v]
    sd = st.median(st.pstdev(v) for v in by_layout.values())
    print(f"\nall: median {st.median(rs):.3f}, {sum(r > limit for r in rs)} of {len(rs)} pairs "
          f"above {limit}; one layout's standard deviation over its draws, median {sd:.3f}; "
          f"{sum(max(v) <= limit for v in by_layout.values())} of {len(by_layout)} layouts "
          f"at or below it in every draw")
    print(f"{n} robots' samples to 90 % over one robot's: median {st.median(counts):.3f}, "
          f"mean {st.mean(counts):.3f}; those samples x 9 s / {n} over one robot's time "
          f"(no walk, shared evenly): median {st.median(no_walk):.3f}, "
          f"{sum(r > limit for r in no_walk)} of {len(no_walk)} above {limit}")


if __name__ == "__main__":
    main(float(sys.argv[1]), sys.argv[2:])
