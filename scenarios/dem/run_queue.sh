#!/usr/bin/env bash
# Run DEM campaigns one after another on one core, starting each only if it can finish in time.
#
#   scenarios/dem/run_queue.sh DEADLINE DECK NAME=SCHEDULE.toml ... [-- -var KEY VALUE ...]
#
# DEADLINE is a time `date -d` understands (e.g. "13:38 UTC"). The first campaign always
# starts; each later one starts only if now + 1.25 x (its simulated time x the wall seconds
# per simulated second of the previous campaign) is before the deadline, otherwise it is
# skipped (and so are the rest). Every campaign is complete on its own (own fill, own
# manifest), so a skipped one costs nothing but data.
set -euo pipefail
[ $# -ge 3 ] || { sed -n '2,10p' "$0" >&2; exit 2; }
DEADLINE=$(date -d "$1" +%s)
DECK=$2
shift 2
JOBS=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
    JOBS+=("$1")
    shift
done
[ $# -gt 0 ] && shift
EXTRA=("$@")
cd "$(dirname "$0")/../.."

t_end() { awk -F'=' '/^t_end_s/{gsub(/ /, "", $2); print $2}' "$1"; }

RATE=
for job in "${JOBS[@]}"; do
    name=${job%%=*}
    sched=${job#*=}
    sim=$(t_end "$sched")
    now=$(date +%s)
    if [ -n "$RATE" ]; then
        est=$(awk -v r="$RATE" -v s="$sim" 'BEGIN{printf "%d", 1.25 * r * s}')
        if [ $((now + est)) -ge "$DEADLINE" ]; then
            echo "$(date -u +%H:%M:%S) skip $name: estimated ${est} s, $((DEADLINE - now)) s left"
            continue
        fi
        echo "$(date -u +%H:%M:%S) start $name: estimated ${est} s, $((DEADLINE - now)) s left"
    else
        echo "$(date -u +%H:%M:%S) start $name (first of the queue), $((DEADLINE - now)) s left"
    fi
    t0=$(date +%s)
    if scenarios/dem/run_campaign.sh "$name" "$DECK" "$sched" "${EXTRA[@]}"; then
        wall=$(( $(date +%s) - t0 ))
        RATE=$(awk -v w="$wall" -v s="$sim" 'BEGIN{print w / s}')
        echo "$(date -u +%H:%M:%S) done $name: ${wall} s wall for ${sim} s simulated"
    else
        echo "$(date -u +%H:%M:%S) FAILED $name; stopping the queue"
        exit 1
    fi
done
