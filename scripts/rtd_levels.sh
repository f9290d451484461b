#!/usr/bin/env bash
# The PBM's residence-time distribution beside the DEM's per-particle exit ages at every
# settled level of a full-blender dataset. Prints a Markdown table (docs/transport.md,
# "RTD at the settled levels").
#
#   bash scripts/rtd_levels.sh [DATASET] [SCENARIO]
#
# DEM: `derom dem levels --json`, the ages of the particles that left over the last 15 s of
# each settled segment (`dem::exit_ages`). PBM: SCENARIO (default
# scenarios/settled-levels.toml: one run per level from empty, tracer pulse at 200 s),
# matched to the DEM level of the nearest rpm (within 0.5 rpm). Columns "≤ A" restrict both
# sides to ages no longer than A, the time from the DEM level's rpm change to its window:
# the DEM cannot see older particles of that level, so only there are the two comparable
# at every level. The PBM's conditional moments come from its recorded E(s) on the 0.1 s
# record grid (trapezoid rule; F(A) interpolated linearly). The column "without slow stays"
# runs the same scenario with its `stay_phases` line removed (a copy beside it, deleted on
# exit).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data/dem/full-blender.drds}
SCEN=${2:-scenarios/settled-levels.toml}
DEROM=${DEROM:-target/release/derom}
[ -x "$DEROM" ] || cargo build --release --quiet
TMP=$(mktemp -d)
BARE="$(dirname "$SCEN")/.$(basename "$SCEN" .toml).no-stay-phases.toml"
trap 'rm -rf "$TMP" "$BARE"' EXIT
sed '/^stay_phases *=/d' "$SCEN" > "$BARE"
"$DEROM" dem levels "$DATA" --json > "$TMP/levels.json"
"$DEROM" run "$SCEN" -o "$TMP/run" > "$TMP/run.txt"
"$DEROM" run "$BARE" -o "$TMP/bare" --no-plots > "$TMP/bare.txt"
python3 - "$TMP" <<'PY'
import csv, json, math, os, sys
tmp = sys.argv[1]
levels = [l for l in json.load(open(os.path.join(tmp, "levels.json"))) if l["settled"] and l["exit_ages"]]
rep = json.load(open(os.path.join(tmp, "run", "report.json")))
curves = {}
for row in csv.DictReader(open(os.path.join(tmp, "run", "rtd.csv"))):
    curves.setdefault(row["run"], []).append((float(row["age_s"]), float(row["e_per_s"]), float(row["cumulative"])))
bare = {r["label"]: r for r in json.load(open(os.path.join(tmp, "bare", "report.json")))["runs"]}
runs = []
for r in rep["runs"]:
    rpm = float(r["label"].split()[0])
    runs.append((rpm, r, curves[r["label"]], bare[r["label"]]))

def within(curve, a_max):
    """Share F(A) and the conditional mean and sigma^2/tau^2 of E on [0, A] (trapezoid)."""
    m = [0.0, 0.0, 0.0]
    for (s0, e0, _), (s1, e1, _) in zip(curve, curve[1:]):
        if s0 >= a_max:
            break
        if s1 > a_max:  # the last interval ends at A, E interpolated
            e1 = e0 + (e1 - e0) * (a_max - s0) / (s1 - s0)
            s1 = a_max
        h = s1 - s0
        for k in range(3):
            m[k] += 0.5 * h * (e0 * s0 ** k + e1 * s1 ** k)
    tau = m[1] / m[0]
    return m[0], tau, (m[2] / m[0] - tau * tau) / (tau * tau)

def pct(p, d):
    return f"{(p / d - 1) * 100:+.1f} %"

print("| campaign | rpm | DEM τ (s) | PBM τ (s) | DEM σ²/τ² | PBM σ²/τ² | PBM σ²/τ² without slow stays | DEM p95 (s) | PBM p95 (s) | DEM p99 (s) | PBM p99 (s) | A (s) | DEM share ≤ A | PBM share ≤ A | DEM σ²/τ² ≤ A | PBM σ²/τ² ≤ A |")
print("|---|" + "---|" * 15)
for l in levels:
    rpm, r, curve, b = min(runs, key=lambda x: abs(x[0] - l["rpm"]))
    if abs(rpm - l["rpm"]) > 0.5:
        continue
    e, rtd = l["exit_ages"], r["rtd"]
    a = e["limit_s"]
    share, _, s2w = within(curve, a)
    dw = e["within"]
    print(f"| {l['campaign']} | {l['rpm']:.1f} | {e['all']['mean_s']:.2f} | {rtd['mean_residence_time_s']:.2f} ({pct(rtd['mean_residence_time_s'], e['all']['mean_s'])}) "
          f"| {e['all']['sigma2_theta']:.3f} | {rtd['sigma2_over_tau2']:.3f} ({pct(rtd['sigma2_over_tau2'], e['all']['sigma2_theta'])}) "
          f"| {b['rtd']['sigma2_over_tau2']:.3f} ({pct(b['rtd']['sigma2_over_tau2'], e['all']['sigma2_theta'])}) "
          f"| {e['all']['p95_s']:.2f} | {rtd['p95_s']:.2f} ({pct(rtd['p95_s'], e['all']['p95_s'])}) "
          f"| {e['all']['p99_s']:.2f} | {rtd['p99_s']:.2f} ({pct(rtd['p99_s'], e['all']['p99_s'])}) "
          f"| {a:.1f} | {e['share_within']:.3f} | {share:.3f} | {dw['sigma2_theta']:.3f} | {s2w:.3f} ({pct(s2w, dw['sigma2_theta'])}) |")
PY
