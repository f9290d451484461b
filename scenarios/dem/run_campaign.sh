#!/usr/bin/env bash
# Run one DEM campaign and write its manifest.
#
#   scenarios/dem/run_campaign.sh NAME DECK SCHEDULE.toml [-var KEY VALUE ...]
#
# - turns SCHEDULE.toml into a LIGGGHTS include with target/release/derom (at the deck's dt,
#   or the one given with -var dt);
# - runs LIGGGHTS in /work/dem_runs/NAME (override the parent folder with DEM_RUNS=...),
#   one rank unless NP=N is set (then mpirun -np N);
# - writes /work/dem_runs/NAME/campaign.toml: name, geometry, deck, deck_sha256, schedule,
#   dt_s, dump, log, outflow, wall_time_s, seed, engine_version, command, notes,
#   [parameters] (every numeric index variable of the deck, defaults overridden by -var),
#   [feed] (full blender: rate_per_s, material1_fraction); the manifest is written by
#   write_manifest.sh (NOTES_EXTRA=TEXT adds to its notes).
# Refuses to reuse a run folder that already holds a log unless FORCE=1.
# With DEADLINE="13:37 UTC" (anything `date -d` reads), LIGGGHTS is stopped at that time if
# still running; the campaign is then cut at its last complete dump frame: the last frame
# file is dropped, outflow rows after the cut are dropped, schedule_cut.toml (the schedule
# ending at the cut) replaces the schedule in the manifest and the notes say so.
set -euo pipefail

if [ $# -lt 3 ]; then
    sed -n '2,15p' "$0" >&2
    exit 2
fi
NAME=$1
DECK=$2
SCHEDULE_TOML=$3
shift 3
EXTRA=("$@")

REPO=$(cd "$(dirname "$0")/../.." && pwd)
cd "$REPO"
DEROM=${DEROM:-$REPO/target/release/derom}
RUNS=${DEM_RUNS:-/work/dem_runs}
RUN=$RUNS/$NAME
NP=${NP:-1}

[ -f "$DECK" ] || { echo "no deck $DECK" >&2; exit 2; }
[ -f "$SCHEDULE_TOML" ] || { echo "no schedule $SCHEDULE_TOML" >&2; exit 2; }
[ -x "$DEROM" ] || { echo "no $DEROM: run 'nice cargo build --release'" >&2; exit 2; }
DECK_REL=$(realpath --relative-to="$REPO" "$DECK")
SCHEDULE_ABS=$(realpath "$SCHEDULE_TOML")

if [ -e "$RUN/log.liggghts" ] && [ "${FORCE:-0}" != 1 ]; then
    echo "$RUN already holds a run (FORCE=1 to overwrite)" >&2
    exit 2
fi
mkdir -p "$RUN/dump"
rm -f "$RUN/schedule_cut.toml" "$RUN/stopped_at_deadline" "$RUN/campaign.toml"

# Deck variables: index-style defaults, then -var overrides.
declare -A VARS
while read -r _ key _ val _; do
    VARS[$key]=$val
done < <(grep -E '^variable[[:space:]]+[A-Za-z_0-9]+[[:space:]]+index[[:space:]]' "$DECK")
i=0
while [ $i -lt ${#EXTRA[@]} ]; do
    if [ "${EXTRA[$i]}" = "-var" ] && [ $((i + 2)) -lt $((${#EXTRA[@]} + 1)) ]; then
        VARS[${EXTRA[$((i + 1))]}]=${EXTRA[$((i + 2))]}
        i=$((i + 3))
    else
        echo "extra arguments must be '-var KEY VALUE' triples, got '${EXTRA[$i]}'" >&2
        exit 2
    fi
done
DT=${VARS[dt]:?deck has no dt variable}
SEED=${VARS[seed]:-}

case "$(basename "$DECK")" in
    periodic*) GEOMETRY=periodic-section ;;
    full_blender*) GEOMETRY=full-blender ;;
    *) GEOMETRY=${GEOMETRY:?set GEOMETRY for deck $DECK} ;;
esac

cp "$SCHEDULE_ABS" "$RUN/schedule.toml"
"$DEROM" dem schedule --liggghts "$SCHEDULE_ABS" --dt "$DT" -o "$RUN/schedule.in"

CMD=(liggghts -in "$DECK_REL" -var out "$RUN" -var schedule "$RUN/schedule.in" "${EXTRA[@]}" -log "$RUN/log.liggghts")
if [ "$NP" -gt 1 ]; then
    CMD=(mpirun --allow-run-as-root -np "$NP" "${CMD[@]}")
fi
printf '%q ' "${CMD[@]}" > "$RUN/command.txt"
echo >> "$RUN/command.txt"
echo "campaign $NAME: $(cat "$RUN/command.txt")"
date -u +%Y-%m-%dT%H:%M:%SZ > "$RUN/started_utc"

T0=$(date +%s.%N)
set +e
"${CMD[@]}" > "$RUN/stdout.txt" 2> "$RUN/stderr.txt" &
LPID=$!
WPID=
if [ -n "${DEADLINE:-}" ]; then
    DL=$(date -d "$DEADLINE" +%s)
    ( while kill -0 "$LPID" 2>/dev/null; do
          if [ "$(date +%s)" -ge "$DL" ]; then
              echo "deadline $DEADLINE reached" > "$RUN/stopped_at_deadline"
              kill "$LPID"
              exit 0
          fi
          sleep 5
      done ) &
    WPID=$!
fi
wait "$LPID"
RC=$?
[ -n "$WPID" ] && wait "$WPID" 2>/dev/null
set -e
CUT=
if [ -f "$RUN/stopped_at_deadline" ]; then
    # Cut at the last complete frame: drop the newest frame file (it may be half written).
    last=$(find "$RUN/dump" -name '*.dump' | sed 's/.*_\([0-9]*\)\.dump$/\1/' | sort -n | tail -n 1)
    [ -n "$last" ] && rm -f "$RUN/dump/"*"_$last.dump"
    step=$(find "$RUN/dump" -name '*.dump' | sed 's/.*_\([0-9]*\)\.dump$/\1/' | sort -n | tail -n 1)
    CUT=$(awk -v s="${step:-0}" -v dt="$DT" 'BEGIN{printf "%.10g", s * dt}')
    awk -v t="$CUT" '
        /^t_end_s/ {next}
        /^\[\[step\]\]/ {flush(); blk = $0 "\n"; ts = ""; next}
        /^t_s/ {ts = $3}
        {if (blk != "") blk = blk $0 "\n"; else if ($0 !~ /^#/ && $0 != "") head = head $0 "\n"}
        function flush() {if (blk != "" && ts + 0 < t + 0) out = out "\n" blk; blk = ""}
        END {flush(); printf "t_end_s = %s\n%s%s", (t ~ /[.e]/ ? t : t ".0"), head, out}
    ' "$SCHEDULE_ABS" > "$RUN/schedule_cut.toml"
    if [ -f "$RUN/outflow.txt" ]; then
        awk -v t="$CUT" 'NR == 1 || (NF >= 9 && $2 + 0 <= t + 0)' "$RUN/outflow.txt" > "$RUN/outflow.cut" &&
            mv "$RUN/outflow.cut" "$RUN/outflow.txt"
    fi
fi
T1=$(date +%s.%N)
WALL=$(awk -v a="$T0" -v b="$T1" 'BEGIN{printf "%.1f", b - a}')
date -u +%Y-%m-%dT%H:%M:%SZ > "$RUN/finished_utc"
echo "$RC" > "$RUN/exit_code"

WALL_S=$WALL RC=$RC scenarios/dem/write_manifest.sh "$NAME" "$DECK" "$SCHEDULE_TOML" "${EXTRA[@]}"
echo "campaign $NAME finished: rc $RC${CUT:+ (cut at t = $CUT s)}, wall ${WALL} s, manifest $RUN/campaign.toml"
[ -n "$CUT" ] && exit 0
exit "$RC"
