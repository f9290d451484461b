#!/usr/bin/env bash
# The slow-stay table of the PBM's reservoirs (data/dem/stay-phases.toml, `[pbm]
# stay_phases` of the full-blender scenarios) from the DEM-v2 campaigns' stay lengths: the
# parts under data/dem/checkpoints/ joined per campaign, then `derom dem phases` over the
# settled segments of both. Prints the fitted cells (Markdown).
#
#   bash scripts/stay_phases.sh [OUT]        (default data/dem/stay-phases.toml)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=$(realpath -m "${1:-data/dem/stay-phases.toml}")
DEROM=$(realpath "${DEROM:-target/release/derom}")
[ -x "$DEROM" ] || { cargo build --release --quiet; DEROM=$(realpath target/release/derom); }
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
names=()
for c in full-v2-descending full-v2-low; do
    # shellcheck disable=SC2046
    "$DEROM" dem join $(ls -v data/dem/checkpoints/$c/part-*.drds) -o "$TMP/$c.drds" > /dev/null
    names+=("$c.drds")
done
cd "$TMP"
"$DEROM" dem phases "${names[@]}" -o "$OUT"
