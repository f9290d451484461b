#!/usr/bin/env bash
# Set up a campaign's run folder from its checkpoint (scenarios/dem/checkpoint.sh) so that
# scenarios/dem/campaigns_v2.sh continues it with RESUME=1 from the stored restart.
#
#   scenarios/dem/restore.sh NAME
#
# Does nothing when the run folder already holds a run or the campaign is done. The
# restored folder holds the restart, the previous part's log (RESUME moves it to parts/),
# the wall time of the earlier parts, so the next manifest's wall_time_s is the sum, and
# the bed at the restart (bed_in.txt, which checkpoint.sh passes to the ingest).
set -euo pipefail
NAME=${1:?usage: restore.sh NAME}
REPO=$(cd "$(dirname "$0")/../.." && pwd)
RUN=${DEM_RUNS:-/work/dem_runs}/$NAME
CK=$REPO/data/dem/checkpoints/$NAME
[ -d "$CK" ] || { echo "$NAME: no checkpoint"; exit 0; }
[ -f "$CK/done" ] && { echo "$NAME: done"; exit 0; }
[ -e "$RUN/log.liggghts" ] && { echo "$NAME: $RUN already holds a run"; exit 0; }
R=$(find "$CK" -maxdepth 1 -name '*.restart.gz' | head -n 1)
[ -n "$R" ] || { echo "$CK: no restart" >&2; exit 2; }
K=$(find "$CK" -maxdepth 1 -name 'part-*.drds' | wc -l)
mkdir -p "$RUN/restart" "$RUN/dump"
gunzip -c "$R" > "$RUN/restart/$(basename "$R" .gz)"
gunzip -c "$CK/part-$K.log.gz" > "$RUN/log.liggghts"
cp "$CK/wall_time_s" "$RUN/wall_time_s"
gunzip -c "$CK/bed.txt.gz" > "$RUN/bed_in.txt"
echo "$NAME: restored $(basename "$R" .gz) after $K parts ($(cat "$CK/wall_time_s") s of DEM wall time)"
