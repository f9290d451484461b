#!/usr/bin/env bash
# Write (or rewrite) the campaign manifest of a finished run without running LIGGGHTS again.
#
#   WALL_S=SECONDS [RC=0] scenarios/dem/write_manifest.sh NAME DECK SCHEDULE.toml [-var KEY VALUE ...]
#
# Same arguments and manifest as run_campaign.sh (which see), for a run folder
# /work/dem_runs/NAME (DEM_RUNS=... to override) whose LIGGGHTS run has finished; WALL_S is
# its wall time in seconds. NOTES_EXTRA=TEXT is appended to the notes.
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

mkdir -p "$RUN/dump"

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

[ -f "$RUN/log.liggghts" ] || { echo "no $RUN/log.liggghts" >&2; exit 2; }
WALL=${WALL_S:?set WALL_S to the wall time of the run in seconds}
RC=${RC:-0}
CUT=
if [ -f "$RUN/schedule_cut.toml" ]; then
    SCHEDULE_ABS=$RUN/schedule_cut.toml
    CUT=$(awk -F'=' '/^t_end_s/{gsub(/ /, "", $2); print $2}' "$SCHEDULE_ABS")
fi
[ -f "$RUN/command.txt" ] || { echo "no $RUN/command.txt" >&2; exit 2; }
ENGINE=$(head -n 1 "$RUN/log.liggghts" 2>/dev/null | sed -e 's/^LIGGGHTS (Version //' -e 's/)$//' || true)
NFRAMES=$(find "$RUN/dump" -name '*.dump' -o -name '*.dump.gz' | wc -l)
MAXATOMS=$(awk '/^ *Step +Time +Atoms/{h=1; next} h && $1 ~ /^[0-9]+$/ && NF > 3 {if ($3 > m) m = $3} /^Loop time/{h=0} END{print m + 0}' "$RUN/log.liggghts" 2>/dev/null || echo 0)

toml_str() { # TOML basic string
    local s=$1
    s=${s//\\/\\\\}
    s=${s//\"/\\\"}
    printf '"%s"' "$s"
}
fnum() { # a TOML float
    awk -v x="$1" 'BEGIN{s = sprintf("%.15g", x); if (s ~ /^-?[0-9]+$/) s = s ".0"; print s}'
}
is_num() { [[ $1 =~ ^[-+]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][-+]?[0-9]+)?$ ]]; }

NOTES="exit code $RC; $NFRAMES dump frames; max particles $MAXATOMS"
if [ "$GEOMETRY" = periodic-section ]; then
    NOTES="$NOTES; periodic section: no weir, feed or net throughput (Table 1 weir ratio not modelled); material 1 loaded in y<0, material 2 in y>0 with a divider removed at the first schedule step"
else
    NOTES="$NOTES; full blender: fill from empty with continuous feed through two inlets (material 1 at y<0, material 2 at y>0), outflow recorded and deleted at the outlet plane behind the weir"
fi
if [ -n "$CUT" ]; then
    NOTES="$NOTES; stopped at the deadline ($(cat "$RUN/stopped_at_deadline")): cut at t = $CUT s, $([ "${CUT_AT_RESTART:-0}" = 1 ] && echo "the newest restart (the next part starts from it)" || echo "the last complete frame"); schedule_cut.toml is the schedule up to the cut"
elif [ "$RC" != 0 ]; then
    NOTES="$NOTES; RUN FAILED: see stderr.txt / log.liggghts"
fi
if [ -f "$RUN/lineage.toml" ]; then
    NOTES="$NOTES; lineage: started from restart $(awk -F' = ' '/^restart_from/{gsub(/"/, "", $2); print $2}' "$RUN/lineage.toml") of campaign $(awk -F' = ' '/^parent_campaign/{gsub(/"/, "", $2); print $2}' "$RUN/lineage.toml") at t = $(awk -F' = ' '/^restart_time_s/{print $2}' "$RUN/lineage.toml") s (a settled bed, not filled from empty)"
fi
if [ -d "$RUN/parts" ]; then
    NOTES="$NOTES; run in $(( $(find "$RUN/parts" -mindepth 1 -maxdepth 1 -type d | wc -l) + 1 )) parts, each continued from the previous part's newest restart (parts/K/: earlier logs and wall times)"
fi
[ -n "${NOTES_EXTRA:-}" ] && NOTES="$NOTES; $NOTES_EXTRA"

M=$RUN/campaign.toml
{
    echo "name = $(toml_str "$NAME")"
    echo "geometry = $(toml_str "$GEOMETRY")"
    echo "deck = $(toml_str "$DECK_REL")"
    echo "deck_sha256 = $(toml_str "$(sha256sum "$DECK" | cut -d' ' -f1)")"
    echo "schedule = $(toml_str "$SCHEDULE_ABS")"
    echo "dt_s = $(fnum "$DT")"
    echo "dump = $(toml_str "$RUN/dump/*.dump")"
    echo "log = $(toml_str "$RUN/log.liggghts")"
    if [ -f "$RUN/outflow.txt" ]; then
        echo "outflow = $(toml_str "$RUN/outflow.txt")"
    fi
    echo "wall_time_s = $WALL"
    if [ -n "$SEED" ] && is_num "$SEED"; then
        echo "seed = $SEED"
    fi
    echo "engine_version = $(toml_str "$ENGINE")"
    echo "command = $(toml_str "$(cat "$RUN/command.txt" | sed 's/ *$//')")"
    echo "notes = $(toml_str "$NOTES")"
    echo
    echo "[parameters]"
    for k in $(printf '%s\n' "${!VARS[@]}" | sort); do
        v=${VARS[$k]}
        if [ "$k" != seed ] && is_num "$v"; then
            echo "$k = $(fnum "$v")"
        fi
    done
    if [ -n "${VARS[feed_rate]:-}" ]; then
        echo
        echo "[feed]"
        echo "rate_per_s = $(fnum "${VARS[feed_rate]}")"
        echo "material1_fraction = $(fnum "${VARS[feed_frac1]:-0.5}")"
    fi
} > "$M.tmp"
mv "$M.tmp" "$M"
echo "manifest $M written"
