#!/usr/bin/env python3
"""Statistics of a stored derom dataset (.drds v1 to v4) quoted in docs/ and data/dem/README.md.

    python3 scripts/dataset_stats.py data/dem/periodic-case1.drds

Prints particles per cell, the fraction of cells below 10 particles (all cells, and those
whose centre lies inside the drum of radius 0.04 m for the periodic section), and, over the
active cells (>= 10 particles in >= 50 % of the samples), the share of each velocity
component's variance that lies within constant-rpm segments; for the full blender, the
hold-up and outlet cells with > 30 particles per segment. A v2 dataset (frames averaged per
sample) is read with its mean counts; its frames per sample are printed. Needs numpy.
"""
import gzip
import json
import struct
import sys

import numpy as np


def read(path):
    b = open(path, "rb").read()
    version = struct.unpack("<I", b[8:12])[0]
    if b[:8] != b"DEROMDS\n" or version not in (1, 2, 3, 4):
        sys.exit(f"{path}: not a derom dataset of version 1 to 4")
    d = gzip.decompress(b[12:])
    n = struct.unpack("<Q", d[:8])[0]
    h = json.loads(d[8 : 8 + n])
    m = h["mesh"]
    nc = m["nx"] * m["ny"] * m["nz"]
    ns = len(h["samples"])
    fields = [("n1", "<u4"), ("n2", "<u4"), ("u", "<f4", 3), ("v", "<f4", 3)]
    averaged = "frames_per_sample" in h
    if averaged:
        fields += [("m1", "<f4"), ("m2", "<f4")]
    if version >= 4:
        return read_packed(h, d, 8 + n, ns, nc, np.dtype(fields), averaged)
    size = 40 if averaged else 32
    off = 8 + n + ns * nc * size
    rec = np.frombuffer(d[8 + n : off], dtype=np.dtype(fields)).reshape(ns, nc)
    h["_moves"] = None
    if h.get("transport"):
        off += 24 * sum(c.get("n_exits", 0) for c in h["campaigns"])
        moves = []
        for _ in range(ns):
            _dur, _iv, nm = struct.unpack("<dII", d[off : off + 16])
            off += 16 + 16 * nc
            mv = np.frombuffer(d[off : off + 12 * nm], dtype="<u4").reshape(nm, 3)
            off += 12 * nm
            moves.append(mv)
            if h.get("transport_stays"):  # version 3: u32 n_stays, then 12-byte records
                (nst,) = struct.unpack("<I", d[off : off + 4])
                off += 4 + 12 * nst
        h["_moves"] = moves
    return h, rec


def varint(d, off):
    v, shift = 0, 0
    while True:
        b = d[off]
        off += 1
        v |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return v, off


def unzigzag(v):
    return (v >> 1) ^ -(v & 1)


def read_packed(h, d, off, ns, nc, dtype, averaged):
    """Version 4: packed cell records and transport (layout in dem/src/dataset/packed.rs)."""
    rec = np.zeros((ns, nc), dtype=dtype)
    fps = h.get("frames_per_sample")
    for s in range(ns):
        f = max(fps[s], 1) if averaged else 1
        for c in range(nc):
            tag, off = varint(d, off)
            if tag == 0:
                continue
            r = rec[s, c]
            if tag == 1:
                s1, off = varint(d, off)
                s2, off = varint(d, off)
                if averaged:
                    m = np.float32(s1 / f), np.float32(s2 / f)
                    r["m1"], r["m2"] = m
                    r["n1"], r["n2"] = round(float(m[0])), round(float(m[1]))
                else:
                    r["n1"], r["n2"] = s1, s2
            else:
                r["n1"], r["n2"] = struct.unpack("<II", d[off : off + 8])
                off += 8
            st = struct.unpack("<6f", d[off : off + 24])
            off += 24
            r["u"], r["v"] = st[:3], st[3:]
            if tag == 2 and averaged:
                r["m1"], r["m2"] = struct.unpack("<2f", d[off : off + 8])
                off += 8
    h["_moves"] = None
    if h.get("transport"):
        off += 24 * sum(c.get("n_exits", 0) for c in h["campaigns"])
        moves = []
        for _ in range(ns):
            off += 8
            _iv, off = varint(d, off)
            nm, off = varint(d, off)
            for _ in range(nc):
                code, off = varint(d, off)
                off += 4 if code == 1 else 0
                for _ in range(3):
                    _, off = varint(d, off)
            mv = np.zeros((nm, 3), dtype="<u4")
            prev = 0
            for k in range(nm):
                a, off = varint(d, off)
                b, off = varint(d, off)
                cnt, off = varint(d, off)
                fr = prev + unzigzag(a)
                mv[k] = (fr, fr + unzigzag(b), cnt)
                prev = fr
            moves.append(mv)
            if h.get("transport_stays"):
                nst, off = varint(d, off)
                for _ in range(3 * nst):
                    _, off = varint(d, off)
        h["_moves"] = moves
    return h, rec


def main(path):
    h, r = read(path)
    s = h["samples"]
    m = h["mesh"]
    if "m1" in r.dtype.names:
        tot = (r["m1"] + r["m2"]).astype(float)
        f = np.array(h["frames_per_sample"])
        print(f"frames per sample: {f.min()}-{f.max()}, mean {f.mean():.2f}")
    else:
        tot = (r["n1"] + r["n2"]).astype(float)
    print(f"{len(s)} samples, {r.shape[1]} cells, mean {tot.mean():.1f} particles per cell")
    print(f"cells below 10 particles: {100 * (tot < 10).mean():.1f} % of all")
    ny, nz = m["ny"], m["nz"]
    yc = m["lo"][1] + (np.arange(ny) + 0.5) * (m["hi"][1] - m["lo"][1]) / ny
    zc = m["lo"][2] + (np.arange(nz) + 0.5) * (m["hi"][2] - m["lo"][2]) / nz
    inside = np.array([np.hypot(yc[(c // nz) % ny], zc[c % nz]) < 0.04 for c in range(r.shape[1])])
    if m["geometry"] == "periodic-section":
        print(f"  {100 * (tot[:, inside] < 10).mean():.1f} % of the {inside.sum()} cells inside the drum")
    rpm = np.array([x["rpm"] for x in s])
    camp = np.array([x["campaign"] for x in s])
    seg = np.cumsum(np.r_[1, (np.diff(rpm) != 0) | (np.diff(camp) != 0)])
    act = (tot >= 10).mean(0) >= 0.5
    for c, name in enumerate(["u_x", "u_y", "u_z"]):
        u = r["u"][:, :, c][:, act].astype(float)
        total = u.var(0).mean()
        # Pooled within-segment variance, weighted by segment length: total = within +
        # between, so the share is at most 100 % (an unweighted mean of segment variances
        # is not, where short transient segments vary most).
        within = sum((seg == k).sum() * u[seg == k].var(0).mean() for k in np.unique(seg)) / len(seg)
        print(f"{name}: within-segment share of the variance over {act.sum()} active cells: {100 * within / total:.0f} %")
    if h["_moves"] is not None:
        nx, ny, nz = m["nx"], m["ny"], m["nz"]
        def coords(c):
            return c // (ny * nz), (c // nz) % ny, c % nz
        def neighbours(a, b):
            (x1, y1, z1), (x2, y2, z2) = coords(a), coords(b)
            dx = abs(x1 - x2)
            if m["periodic_x"] and nx > 1:
                dx = min(dx, nx - dx)
            return dx + abs(y1 - y2) + abs(z1 - z2) == 1
        by_rpm = {}
        for k in np.unique(seg):
            tot_m = skip = 0
            for i in np.flatnonzero(seg == k):
                for a, b, cnt in h["_moves"][i]:
                    tot_m += int(cnt)
                    skip += 0 if neighbours(int(a), int(b)) else int(cnt)
            r = rpm[np.flatnonzero(seg == k)[0]]
            by_rpm[r] = (tot_m, skip)
        print("moves between cells not sharing a face, per segment (rpm: share of moves):")
        print("  " + ", ".join(f"{r:g}: {100 * sk / max(t, 1):.1f} %" for r, (t, sk) in sorted(by_rpm.items())))
    if m["geometry"] == "full-blender":
        per = m["ny"] * m["nz"]
        out = tot[:, (m["nx"] - 1) * per :]
        for k in np.unique(seg):
            i = np.flatnonzero(seg == k)
            last = i[-100:]  # the last 10 s at 0.1 s sampling
            n30 = (out[last] > 30).sum(1)
            print(
                f"campaign {camp[i[0]]} rpm {rpm[i[0]]:g}: hold-up {tot[i[0]].sum():.0f} -> {tot[i[-1]].sum():.0f}, "
                f"last 10 s mean {tot[last].sum(1).mean():.0f}; outlet cells > 30: {n30.min()}-{n30.max()}"
            )


if __name__ == "__main__":
    main(sys.argv[1])
