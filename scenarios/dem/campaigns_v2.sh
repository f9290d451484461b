#!/usr/bin/env bash
# The DEM-v2 campaigns, one after another on one core at nice 19; safe to stop at any time
# and to start again: a campaign with a manifest of exit code 0 is skipped, one with
# restarts is continued from its newest restart (RESUME=1), others start afresh.
#
#   nohup scenarios/dem/campaigns_v2.sh > /work/dem_runs/campaigns_v2.log 2>&1 &
#
# ONLY=NAME runs just that campaign, SKIP=NAME all but that one: two queues, one per core
# (LIGGGHTS runs best as one-rank jobs side by side), e.g. ONLY=full-v2-descending beside
# ONLY=full-v2-low once the periodic campaigns are done.
#
# Frames every 0.02 s (the decks' dump_dt), restarts every 2 s simulated. Raw dumps stay in
# /work/dem_runs/NAME/dump until ingested (`derom dem ingest`, which averages the five
# frames of each 0.1 s sample and counts the moves between cells).
set -uo pipefail
cd "$(dirname "$0")/../.."
RUNS=${DEM_RUNS:-/work/dem_runs}
run() {
    local name=$1
    shift
    if [ -n "${ONLY:-}" ] && [ "$ONLY" != "$name" ]; then
        return
    fi
    if [ -z "${ONLY:-}" ] && [ -n "${SKIP:-}" ] && [ "$SKIP" = "$name" ]; then
        return
    fi
    if [ -f "$RUNS/$name/campaign.toml" ] && grep -q '"exit code 0' "$RUNS/$name/campaign.toml" &&
        [ ! -f "$RUNS/$name/stopped_at_deadline" ]; then
        echo "$name: done"
        return
    fi
    if ls "$RUNS/$name/restart/"*.restart > /dev/null 2>&1; then
        RESUME=1 nice -n 19 scenarios/dem/run_campaign.sh "$name" "$@"
    else
        FORCE=1 nice -n 19 scenarios/dem/run_campaign.sh "$name" "$@"
    fi
}
run periodic-case1-v2 scenarios/dem/periodic.in scenarios/dem/schedules/periodic-case1.toml \
    -var geom scenarios/dem/geometry/periodic-case1 -var fill 40.39 -var blade_angle 13.29 \
    -var blade_width 0.02904 -var shaft_angle -7.38
run periodic-case2-v2 scenarios/dem/periodic.in scenarios/dem/schedules/periodic-case2.toml \
    -var geom scenarios/dem/geometry/periodic-case2 -var fill 27.26 -var blade_angle 36.31 \
    -var blade_width 0.0257 -var shaft_angle -19.34
run full-v2-descending scenarios/dem/full_blender.in scenarios/dem/schedules/full-v2-descending.toml \
    -var geom scenarios/dem/geometry/full-blender-weir08 -var weir_h 0.08 -var seed 104729
run full-v2-low scenarios/dem/full_blender.in scenarios/dem/schedules/full-v2-low.toml \
    -var geom scenarios/dem/geometry/full-blender-weir08 -var weir_h 0.08 -var seed 104723
run full-v2-high scenarios/dem/full_blender.in scenarios/dem/schedules/full-v2-high.toml \
    -var geom scenarios/dem/geometry/full-blender-weir08 -var weir_h 0.08 -var seed 104717
