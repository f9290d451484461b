#!/usr/bin/env python3
"""Where the DEM's long-staying particles spend their time, from a run folder's raw dumps.

    python3 scripts/slow_particles.py RUN_DIR T0 T1 [FACTOR]

Reads RUN_DIR/dump/*.dump (LIGGGHTS text dumps, gzipped in place or not) with frame times
in [T0, T1] s (step x 8e-5 s, the deck's dt), bins every particle onto the 6 x 6 x 6 full-blender
mesh (x in [0, 0.33] m, y and z in [-0.05, 0.05] m), and follows each id from its first to
its last frame. A particle whose id vanishes before T1 has left; its age is last - first
frame time. "Slow" particles are those older than FACTOR (default 5) times the median age
of the particles that left. Prints, for slow and other particles, the share of their
particle-frames per cell (the top cells), the longest uninterrupted stay in one cell, and
the share of their time spent in that one longest stay.

The raw dumps are deleted once a campaign part is ingested, so this runs only on a
machine that still holds them (scenarios/dem/run_campaign.sh keeps them until then).
"""
import collections
import gzip
import os
import statistics
import sys

DT = 8e-5
NX, NY, NZ = 6, 6, 6
X0, X1, Y0, Y1, Z0, Z1 = 0.0, 0.33, -0.05, 0.05, -0.05, 0.05


def cell(x, y, z):
    if not (X0 <= x < X1 and Y0 <= y < Y1 and Z0 <= z < Z1):
        return None
    i = int((x - X0) / (X1 - X0) * NX)
    j = int((y - Y0) / (Y1 - Y0) * NY)
    k = int((z - Z0) / (Z1 - Z0) * NZ)
    return (i, j, k)


def frames(run, t0, t1):
    d = os.path.join(run, "dump")
    steps = sorted(int(f.split("_")[-1].split(".")[0]) for f in os.listdir(d) if f.endswith(".dump"))
    for s in steps:
        t = s * DT
        if t < t0 - 1e-9 or t > t1 + 1e-9:
            continue
        p = os.path.join(d, f"full_{s}.dump")
        with open(p, "rb") as fh:
            magic = fh.read(2)
        op = gzip.open if magic == b"\x1f\x8b" else open
        with op(p, "rt") as fh:
            lines = fh.read().split("\n")
        k = next(i for i, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
        cols = lines[k].split()[2:]
        ix, iy, iz, iid = cols.index("x"), cols.index("y"), cols.index("z"), cols.index("id")
        parts = {}
        for l in lines[k + 1:]:
            v = l.split()
            if len(v) < len(cols):
                continue
            parts[int(v[iid])] = cell(float(v[ix]), float(v[iy]), float(v[iz]))
        yield t, parts


def main():
    run, t0, t1 = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    factor = float(sys.argv[4]) if len(sys.argv) > 4 else 5.0
    first, last = {}, {}
    visits = collections.defaultdict(collections.Counter)  # id -> cell -> frames
    run_len = collections.defaultdict(int)  # id -> current uninterrupted frames
    cur = {}
    longest = collections.defaultdict(lambda: (0, None))  # id -> (frames, cell)
    t_last = None
    for t, parts in frames(run, t0, t1):
        for pid, c in parts.items():
            first.setdefault(pid, t)
            last[pid] = t
            if c is None:
                continue
            visits[pid][c] += 1
            if cur.get(pid) == c:
                run_len[pid] += 1
            else:
                cur[pid], run_len[pid] = c, 1
            if run_len[pid] > longest[pid][0]:
                longest[pid] = (run_len[pid], c)
        t_last = t
    gone = [p for p in last if last[p] < t_last - 1e-9 and first[p] > t0 + 1e-9]
    ages = {p: last[p] - first[p] for p in gone}
    med = statistics.median(ages.values())
    slow = [p for p in gone if ages[p] > factor * med]
    rest = [p for p in gone if ages[p] <= factor * med]
    print(f"frames {t0:g}-{t_last:g} s: {len(gone)} particles left, median age {med:.2f} s; "
          f"{len(slow)} older than {factor:g} x median ({len(slow) / len(gone) * 100:.2f} %)")
    for name, group in (("slow", slow), ("other", rest)):
        tot = collections.Counter()
        for p in group:
            tot.update(visits[p])
        n = sum(tot.values())
        top = ", ".join(f"{c}: {v / n * 100:.1f} %" for c, v in tot.most_common(8))
        lf = [longest[p][0] * 0.02 for p in group]
        share = [longest[p][0] / max(1, sum(visits[p].values())) for p in group]
        print(f"\n{name} ({len(group)} particles, mean age {statistics.mean(ages[p] for p in group):.2f} s):")
        print(f"  share of particle-frames per cell (i, j, k), top 8: {top}")
        print(f"  longest stay in one cell: median {statistics.median(lf):.2f} s, "
              f"max {max(lf):.2f} s; median share of the particle's time in it {statistics.median(share) * 100:.0f} %")
        lc = collections.Counter(longest[p][1] for p in group)
        print("  cell of that longest stay, top 5: " + ", ".join(f"{c}: {v}" for c, v in lc.most_common(5)))


if __name__ == "__main__":
    main()
