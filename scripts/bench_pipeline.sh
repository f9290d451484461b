#!/usr/bin/env bash
# The real model's costs (`derom bench pipeline`, release) on the stored full blender, for
# the campaign schedule full-w08-a (scenarios/compare-dem-a.toml, 110 s, DEM wall time from
# the campaign's provenance; compare-dem-a-held.toml, the same with the transport held over
# 0.5 s) and the default scenario (300 s), and the wall time of the whole command
# (`derom run SCENARIO --no-plots`, a fresh process each time: start, load, PBM, reports).
# Writes docs/bench-pipeline.md.
#
#   scripts/bench_pipeline.sh [REPS]        (default 5; the first run fits and caches the ROM)
#
# BEFORE_BIN=path/to/derom puts an earlier build's figures beside this one's, measured in
# the same script run (its bench lacks the rows it did not yet report: "–"). The earlier
# build runs a copy of each scenario without the keys it may predate (BEFORE_STRIP, a
# regular expression of keys, default `stay_phases`), written beside it and removed after.
set -euo pipefail
cd "$(dirname "$0")/.."
REPS=${1:-5}
cargo build --release --quiet
BIN=target/release/derom
OUT=docs/bench-pipeline.md
TMP=$(mktemp -d)
STRIP=${BEFORE_STRIP:-stay_phases}
trap 'rm -rf "$TMP" scenarios/.*.before.toml' EXIT
SIDES=(after)
[ -n "${BEFORE_BIN:-}" ] && SIDES=(before after)
SCENS=(compare-dem-a compare-dem-a-held default)
for s in "${SCENS[@]}"; do
    for side in "${SIDES[@]}"; do
        bin=$BIN
        scen=scenarios/$s.toml
        if [ "$side" = before ]; then
            bin=$BEFORE_BIN
            scen=scenarios/.$s.before.toml
            grep -Ev "^($STRIP) *=" "scenarios/$s.toml" > "$scen"
        fi
        "$bin" bench pipeline "$scen" --reps "$REPS" --json > "$TMP/$s.$side.json"
    done
    # The whole command, the builds alternating run by run.
    for i in $(seq "$REPS"); do
        for side in "${SIDES[@]}"; do
            bin=$BIN
            scen=scenarios/$s.toml
            [ "$side" = before ] && bin=$BEFORE_BIN && scen=scenarios/.$s.before.toml
            t0=$(date +%s.%N)
            "$bin" run "$scen" -o "$TMP/run" --no-plots > /dev/null
            t1=$(date +%s.%N)
            echo "$t0 $t1" | awk '{print $2 - $1}' >> "$TMP/$s.$side.command"
        done
    done
done
python3 - "$TMP" "$REPS" "${BEFORE_BIN:-}" "${SIDES[@]}" > "$OUT.tmp" <<'PY'
import json, os, sys
tmp, reps, before_bin, sides = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
scen = ["compare-dem-a", "compare-dem-a-held", "default"]
runs = {(s, d): json.load(open(os.path.join(tmp, f"{s}.{d}.json"))) for s in scen for d in sides}
for (s, d), r in runs.items():
    t = sorted(float(v) for v in open(os.path.join(tmp, f"{s}.{d}.command")))
    r["command_s"] = t[len(t) // 2]
def ms(v): return "–" if v is None else f"{v * 1e3:,.1f} ms"
def us(v): return "–" if v is None else f"{v * 1e6:,.1f} µs"
print("# `derom bench pipeline`: the stored full-blender model\n")
print(f"Written by `scripts/bench_pipeline.sh {reps}` (release, medians of {reps}; load average "
      f"{os.getloadavg()[0]:.2f} when it finished, on {os.cpu_count()} cores)"
      + (f"; `before` is `{before_bin}`, run in the same script." if before_bin else ".") + "\n")
cols = [(s, d) for s in scen for d in sides]
print("| part | " + " | ".join(f"{s} ({runs[(s, d)]['t_end_s']:.0f} s){', ' + d if len(sides) > 1 else ''}" for s, d in cols) + " |")
print("|---|" + "---|" * len(cols))
rows = [
    ("load: dataset (its header only on a cache hit), cached model", lambda r: ms(r["model_load_s"])),
    ("of which the model file", lambda r: ms(r.get("model_file_load_s"))),
    ("first field + transport prediction of a loaded model", lambda r: ms(r.get("first_prediction_s"))),
    ("one field prediction", lambda r: us(r["field_prediction_s"])),
    ("one transport prediction", lambda r: us(r["transport_prediction_s"])),
    ("PBM steps / field evaluations", lambda r: f"{r['pbm_steps']:,} / {r['pbm_field_evaluations']:,}"),
    ("PBM run", lambda r: f"{ms(r['pbm_run_s'])} ({r['pbm_step_s'] * 1e3:.3f} ms a step)"),
    ("end to end (load + PBM)", lambda r: ms(r["end_to_end_s"])),
    ("the command, `derom run --no-plots` (a fresh process)", lambda r: ms(r["command_s"])),
    ("DEM wall time of the same schedule", lambda r: "–" if r["dem_wall_s"] is None else f"{r['dem_wall_s']:,.1f} s ({r['dem_campaign']})"),
    ("ratio to the DEM: end to end / PBM alone", lambda r: "–" if r["speedup_end_to_end"] is None else f"{r['speedup_end_to_end']:,.0f}× / {r['speedup_pbm']:,.0f}×"),
    ("ratio to the DEM: the command", lambda r: "–" if r["dem_wall_s"] is None else f"{r['dem_wall_s'] / r['command_s']:,.0f}×"),
]
for name, f in rows:
    print(f"| {name} | " + " | ".join(f(runs[c]) for c in cols) + " |")
PY
mv "$OUT.tmp" "$OUT"
cat "$OUT"
