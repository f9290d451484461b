#!/usr/bin/env bash
# The PBM hold-up at the full blender's settled DEM levels with the velocity fields filled by
# the cell mean and by low-rank imputation, under both closures (the flux closure reads the
# transport fields, which have no fill-in, so it should not move):
#
#   scripts/imputation_pbm.sh
#
# Runs scenarios/settled-levels.toml with `[rom] imputation` and `[pbm] closure` set, and
# prints the last-10-s mean hold-up per rpm.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${DEROM:-target/release/derom}
[ -x "$BIN" ] || cargo build --release
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
for closure in velocity flux; do
    for imp in cell_mean low_rank; do
        sed "s|dataset = \"\.\./data|dataset = \"$PWD/data|; s|^\[rom\]|[rom]\nimputation = \"$imp\"|; s|^\[reports\]|[pbm]\nclosure = \"$closure\"\n\n[reports]|" \
            scenarios/settled-levels.toml > "$TMP/s.toml"
        "$BIN" run "$TMP/s.toml" --json --no-plots -o "$TMP/out" > "$TMP/$closure-$imp.json"
    done
done
python3 - "$TMP" <<'PY'
import json, sys
tmp = sys.argv[1]
print("| closure | imputation | " + " | ".join(f"{r['schedule'][0]['rpm']:g}" for r in json.load(open(f"{tmp}/flux-cell_mean.json"))["runs"]) + " |")
print("|---|---|" + "---|" * 8)
for closure in ["velocity", "flux"]:
    for imp in ["cell_mean", "low_rank"]:
        v = json.load(open(f"{tmp}/{closure}-{imp}.json"))
        print(f"| {closure} | {imp} | " + " | ".join(f"{r['last_10s_mean']['holdup_particles']:.0f}" for r in v["runs"]) + " |")
PY
