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
# Refuses to reuse a run folder that already holds a log unless FORCE=1 or RESUME=1.
# Refuses a seed LIGGGHTS would reject (it aborts through MPI_ABORT with no message): the
# seed must be a prime above 10000 and differ from every other seed the deck gives its fixes.
# Restarts (the decks write one every restart_every_s simulated seconds to NAME/restart/):
# - RESUME=1: continue NAME from its newest restart: the earlier part's log, stdout and
#   outflow move to NAME/parts/K/, dump frames and outflow rows after the restart are
#   dropped, and the schedule include starts at the restart's step (`derom dem schedule
#   --from-step`); the parts' outflow rows are joined at the end and the manifest's
#   wall_time_s is the sum over parts (each part's in NAME/parts/K/wall_time_s).
# - BRANCH_FROM=RUN/restart/X_STEP.restart: a new campaign that starts from another
#   campaign's restart (a settled bed) instead of filling from empty; SCHEDULE.toml is in
#   the same absolute time, and its steps before the restart's time are skipped. The
#   manifest records the lineage (restart_from, parent campaign, restart step).
# With DEADLINE="2026-12-18 13:37 UTC" (anything `date -d` reads; a time already past is
# refused before the run folder is touched), LIGGGHTS is stopped at that time if still
# running; the campaign is then cut at its last complete dump frame: the last frame file is
# dropped, outflow rows after the cut are dropped, schedule_cut.toml (the schedule
# ending at the cut) replaces the schedule in the manifest and the notes say so. With
# CUT_AT_RESTART=1 as well, the cut is at the newest restart (frames after it are dropped):
# the part then ends exactly where a resumed part starts (scenarios/dem/checkpoint.sh).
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
# A deadline already past would stop the part at once (`date -d "00:42 UTC"` is today's).
if [ -n "${DEADLINE:-}" ]; then
    DL=$(date -d "$DEADLINE" +%s 2> /dev/null) ||
        { echo "DEADLINE=\"$DEADLINE\": not a time that date -d reads" >&2; exit 2; }
    [ "$DL" -gt "$(date +%s)" ] || {
        echo "DEADLINE=\"$DEADLINE\" is $(date -u -d "@$DL" '+%F %H:%M UTC'), already past (give the date too)" >&2
        exit 2
    }
fi
DECK_REL=$(realpath --relative-to="$REPO" "$DECK")
SCHEDULE_ABS=$(realpath "$SCHEDULE_TOML")

if [ -e "$RUN/log.liggghts" ] && [ "${FORCE:-0}" != 1 ] && [ "${RESUME:-0}" != 1 ]; then
    echo "$RUN already holds a run (FORCE=1 to overwrite, RESUME=1 to continue it)" >&2
    exit 2
fi
if [ "${RESUME:-0}" = 1 ] && [ -n "${BRANCH_FROM:-}" ]; then
    echo "RESUME=1 and BRANCH_FROM are exclusive" >&2
    exit 2
fi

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

is_prime() {
    local n=$1 d=2
    [ "$n" -ge 2 ] || return 1
    while [ $((d * d)) -le "$n" ]; do
        [ $((n % d)) -ne 0 ] || return 1
        d=$((d + 1))
    done
}
if [ -n "$SEED" ]; then
    if ! [[ $SEED =~ ^[0-9]+$ ]] || [ "$SEED" -le 10000 ] || ! is_prime "$SEED"; then
        echo "seed $SEED: LIGGGHTS needs a prime above 10000" >&2
        exit 2
    fi
    # Literal seeds of the deck's other fixes (particle templates, distributions, inserts).
    OTHER=$(grep -v '^[[:space:]]*#' "$DECK" | grep -oE '(particletemplate/sphere|particledistribution/discrete|seed) [0-9]+' |
        awk '{print $2}' | sort -u)
    for o in $OTHER; do
        if [ "$o" = "$SEED" ]; then
            echo "seed $SEED: $DECK already uses $SEED for another fix; LIGGGHTS needs distinct seeds" >&2
            exit 2
        fi
    done
fi

# Restart lineage: where this part starts.
FROM_STEP=0
RESTART_FROM=none
PART=0
if [ "${RESUME:-0}" = 1 ]; then
    [ -e "$RUN/log.liggghts" ] || { echo "RESUME=1: $RUN holds no run" >&2; exit 2; }
    RESTART_FROM=$(find "$RUN/restart" -name '*.restart' 2>/dev/null |
        awk -F_ '{s=$NF; sub(/\.restart$/, "", s); print s, $0}' | sort -n | tail -n 1 | cut -d' ' -f2-)
    [ -n "$RESTART_FROM" ] || { echo "RESUME=1: no restart in $RUN/restart" >&2; exit 2; }
    FROM_STEP=$(basename "$RESTART_FROM" .restart | sed 's/.*_//')
    mkdir -p "$RUN/parts"
    PART=$(find "$RUN/parts" -mindepth 1 -maxdepth 1 -type d | wc -l)
    mkdir -p "$RUN/parts/$PART"
    if [ ! -f "$RUN/wall_time_s" ] && [ -f "$RUN/started_utc" ]; then
        # A part that was killed (session end): its wall time runs to its log's last write.
        echo $(( $(stat -c %Y "$RUN/log.liggghts") - $(date -d "$(cat "$RUN/started_utc")" +%s) )) > "$RUN/wall_time_s"
    fi
    for f in log.liggghts stdout.txt stderr.txt outflow.txt command.txt started_utc finished_utc exit_code wall_time_s; do
        [ -e "$RUN/$f" ] && mv "$RUN/$f" "$RUN/parts/$PART/"
    done
    CUT_T=$(awk -v s="$FROM_STEP" -v dt="$DT" 'BEGIN{printf "%.10g", s * dt}')
    if [ -f "$RUN/parts/$PART/outflow.txt" ]; then
        awk -v t="$CUT_T" 'NR == 1 || (NF >= 9 && $2 + 0 <= t + 0)' "$RUN/parts/$PART/outflow.txt" > "$RUN/parts/$PART/outflow.cut" &&
            mv "$RUN/parts/$PART/outflow.cut" "$RUN/parts/$PART/outflow.txt"
    fi
    for f in "$RUN"/dump/*.dump "$RUN"/dump/*.dump.gz; do
        [ -e "$f" ] || continue
        st=$(basename "$f" | sed -e 's/\.gz$//' -e 's/\.dump$//' -e 's/.*_//')
        [ "$st" -gt "$FROM_STEP" ] && rm -f "$f"
    done
    echo "campaign $NAME: resuming from $RESTART_FROM (step $FROM_STEP, part $((PART + 1)))"
elif [ -n "${BRANCH_FROM:-}" ]; then
    [ -f "$BRANCH_FROM" ] || { echo "BRANCH_FROM: no restart $BRANCH_FROM" >&2; exit 2; }
    RESTART_FROM=$(realpath "$BRANCH_FROM")
    FROM_STEP=$(basename "$RESTART_FROM" .restart | sed 's/.*_//')
    [[ $FROM_STEP =~ ^[0-9]+$ ]] || { echo "BRANCH_FROM: $BRANCH_FROM is not named NAME_STEP.restart" >&2; exit 2; }
fi
if [ "${RESUME:-0}" != 1 ]; then
    rm -rf "$RUN/dump" "$RUN/restart" "$RUN/parts"
    rm -f "$RUN/lineage.toml"
fi
mkdir -p "$RUN/dump"
rm -f "$RUN/schedule_cut.toml" "$RUN/stopped_at_deadline" "$RUN/campaign.toml"
if [ -n "${BRANCH_FROM:-}" ]; then
    parent_run=$(dirname "$(dirname "$RESTART_FROM")")
    {
        echo "restart_from = \"$RESTART_FROM\""
        echo "parent_campaign = \"$(basename "$parent_run")\""
        echo "restart_step = $FROM_STEP"
        echo "restart_time_s = $(awk -v s="$FROM_STEP" -v dt="$DT" 'BEGIN{printf "%.10g", s * dt}')"
    } > "$RUN/lineage.toml"
fi

case "$(basename "$DECK")" in
    periodic*) GEOMETRY=periodic-section ;;
    full_blender*) GEOMETRY=full-blender ;;
    *) GEOMETRY=${GEOMETRY:?set GEOMETRY for deck $DECK} ;;
esac

cp "$SCHEDULE_ABS" "$RUN/schedule.toml"
"$DEROM" dem schedule --liggghts "$SCHEDULE_ABS" --dt "$DT" --from-step "$FROM_STEP" -o "$RUN/schedule.in"

CMD=(liggghts -in "$DECK_REL" -var out "$RUN" -var schedule "$RUN/schedule.in" -var resume "$([ "$RESTART_FROM" = none ] && echo 0 || echo 1)" -var restart_from "$RESTART_FROM" "${EXTRA[@]}" -log "$RUN/log.liggghts")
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
    if [ "${CUT_AT_RESTART:-0}" = 1 ]; then
        # Cut at the newest restart instead, so that the next part (RESUME=1, perhaps on
        # another machine after scenarios/dem/checkpoint.sh) continues exactly where this
        # part's frames end: frames after the restart's step are dropped.
        rs=$(find "$RUN/restart" -name '*.restart' 2>/dev/null | sed 's/.*_\([0-9]*\)\.restart$/\1/' | sort -n | tail -n 1)
        if [ -n "$rs" ] && [ -n "$step" ] && [ "$rs" -lt "$step" ]; then
            for f in "$RUN"/dump/*.dump; do
                [ -e "$f" ] || continue
                st=$(basename "$f" .dump | sed 's/.*_//')
                [ "$st" -gt "$rs" ] && rm -f "$f"
            done
            step=$rs
        fi
    fi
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
echo "$WALL" > "$RUN/wall_time_s"
if [ -d "$RUN/parts" ]; then
    # Join the parts: outflow rows in time order under one header, wall time summed.
    WALL=$(cat "$RUN"/parts/*/wall_time_s "$RUN/wall_time_s" 2>/dev/null | awk '{s += $1} END {printf "%.1f", s}')
    if [ -f "$RUN/outflow.txt" ]; then
        { head -n 1 "$RUN/outflow.txt"
          for p in $(find "$RUN/parts" -mindepth 1 -maxdepth 1 -type d | sort -n -t/ -k2); do
              [ -f "$p/outflow.txt" ] && tail -n +2 "$p/outflow.txt"
          done | cat - <(tail -n +2 "$RUN/outflow.txt") | sort -g -k2,2 | awk '!seen[$1]++'
        } > "$RUN/outflow.joined" && mv "$RUN/outflow.joined" "$RUN/outflow.txt"
    fi
fi
date -u +%Y-%m-%dT%H:%M:%SZ > "$RUN/finished_utc"
echo "$RC" > "$RUN/exit_code"

WALL_S=$WALL RC=$RC scenarios/dem/write_manifest.sh "$NAME" "$DECK" "$SCHEDULE_TOML" "${EXTRA[@]}"
echo "campaign $NAME finished: rc $RC${CUT:+ (cut at t = $CUT s)}, wall ${WALL} s, manifest $RUN/campaign.toml"
[ -n "$CUT" ] && exit 0
exit "$RC"
