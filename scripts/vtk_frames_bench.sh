#!/usr/bin/env bash
# Wall time of `derom run` with VTK frames against the number of frames, for one or two
# binaries side by side (e.g. a build whose frames re-ran the PBM from t = 0 each):
#
#   scripts/vtk_frames_bench.sh [BIN...]        (default: target/release/derom)
#
# The scenario is scenarios/default.toml (300 s) without its tracer pulse (a build that
# re-ran the PBM up to each frame refused frames before the pulse) and with
# `fields = { every_s = E }` for E = 300, 30, 10, 3 (2, 11, 31, 101 frames), plots off,
# model cached (a first run fits).
set -euo pipefail
cd "$(dirname "$0")/.."
BINS=("$@")
[ ${#BINS[@]} -gt 0 ] || BINS=(target/release/derom)
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
for b in "${BINS[@]}"; do
    "$b" run scenarios/default.toml --no-plots -o "$TMP/warm" > /dev/null
done
printf "%-34s %8s %8s\n" binary frames wall_s
for e in 300 30 10 3; do
    sed "s|^\[reports\]|[reports]\nfields = { every_s = $e.0 }|; /^rtd *=/d" scenarios/default.toml \
        > "$TMP/f$e.toml"
    sed -i "s|^dataset = \"\.\./|dataset = \"$PWD/|; s|^dataset = \"data/|dataset = \"$PWD/data/|" "$TMP/f$e.toml"
    for b in "${BINS[@]}"; do
        t0=$(date +%s.%N)
        "$b" run "$TMP/f$e.toml" --no-plots -o "$TMP/out" > /dev/null
        t1=$(date +%s.%N)
        printf "%-34s %8s %8.2f\n" "$b" "$(ls "$TMP/out/fields" | grep -c vtk)" "$(echo "$t1 - $t0" | bc)"
    done
done
