#!/usr/bin/env bash
# Keep a stopped campaign part in the repository, so that a later run on another machine
# continues it (scenarios/dem/restore.sh) and no DEM time is lost with the machine.
#
#   scenarios/dem/checkpoint.sh NAME
#
# Needs a part that has ended (NAME/exit_code): stopped with DEADLINE=... CUT_AT_RESTART=1
# (its frames end at its newest restart) or finished. Writes, under
# data/dem/checkpoints/NAME/:
# - part-K.drds: the part's frames ingested (`derom dem ingest`, dataset NAME-partK);
# - part-K.campaign.toml, part-K.log.gz: its manifest and LIGGGHTS log;
# - NAME_STEP.restart.gz: the newest restart (the previous part's is removed);
# - bed.txt.gz: the particles in the bed at that restart with their entry times (the
#   ingest's --bed-out), so that the next part's exits keep their true residence times;
# - wall_time_s: DEM wall time of all parts so far (s); done: present once finished.
# The parts are joined into one campaign when the last one is in.
set -euo pipefail
NAME=${1:?usage: checkpoint.sh NAME}
REPO=$(cd "$(dirname "$0")/../.." && pwd)
cd "$REPO"
DEROM=${DEROM:-$REPO/target/release/derom}
RUN=${DEM_RUNS:-/work/dem_runs}/$NAME
CK=$REPO/data/dem/checkpoints/$NAME
[ -f "$RUN/exit_code" ] || { echo "$RUN: no part has ended (no exit_code)" >&2; exit 2; }
[ -f "$RUN/campaign.toml" ] || { echo "$RUN: no manifest" >&2; exit 2; }
mkdir -p "$CK"
K=$(( $(find "$CK" -maxdepth 1 -name 'part-*.drds' | wc -l) + 1 ))
T0=$(date +%s.%N)
BED_IN=()
[ -f "$RUN/bed_in.txt" ] && BED_IN=(--bed-in "$RUN/bed_in.txt")
"$DEROM" dem ingest "$RUN/campaign.toml" --name "$NAME-part$K" "${BED_IN[@]}" \
    --bed-out "$RUN/bed_out.txt" -o "$CK/part-$K.drds.tmp"
mv "$CK/part-$K.drds.tmp" "$CK/part-$K.drds"
echo "ingest: $(awk -v a="$T0" -v b="$(date +%s.%N)" 'BEGIN{printf "%.1f", b - a}') s"
cp "$RUN/campaign.toml" "$CK/part-$K.campaign.toml"
gzip -9 -c "$RUN/log.liggghts" > "$CK/part-$K.log.gz"
# This part's wall time (the manifest's wall_time_s sums the parts run in this folder).
awk -F' = ' '/^wall_time_s/{print $2}' "$RUN/campaign.toml" > "$CK/wall_time_s"
if grep -q '"exit code 0' "$RUN/campaign.toml" && [ ! -f "$RUN/stopped_at_deadline" ]; then
    touch "$CK/done"
    rm -f "$CK"/*.restart.gz
else
    R=$(find "$RUN/restart" -name '*.restart' | awk -F_ '{s=$NF; sub(/\.restart$/, "", s); print s, $0}' |
        sort -n | tail -n 1 | cut -d' ' -f2-)
    [ -n "$R" ] || { echo "$RUN: no restart to continue from" >&2; exit 2; }
    rm -f "$CK"/*.restart.gz
    gzip -c "$R" > "$CK/$(basename "$R").gz"
    gzip -9 -c "$RUN/bed_out.txt" > "$CK/bed.txt.gz"
fi
ls -la "$CK"
