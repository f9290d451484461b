#!/usr/bin/env bash
# The PBM over every stored full-blender DEM campaign's own schedule and feed, DEM beside
# PBM per constant-rpm window (means over each window's last 10 s).
#
#   [LOCO=1] [INPUTS=history|paper] [CAMPAIGNS="A B"] [FIT_EXCLUDE="C D"] \
#       [TRANSPORT_MAX_EXACT=N] [TRANSPORT_W_STEP=D] [OUTLET_SATURATION=B] [STAY_PHASES=FILE|none] \
#       [TRANSPORT_EVERY_S=H] [TRANSPORT_HOLD=1] [RESIDENCE_FRACTION=F] \
#       bash scripts/compare_campaigns.sh [CLOSURE] [ROM_DATASET]
#
# CLOSURE: flux (default) or velocity. The ROM is fitted on all campaigns (in-sample: this
# checks the closure on the ROM's own data), or with LOCO=1 on all but the campaign
# compared (leave-one-campaign-out: one fit per campaign). CAMPAIGNS: the campaigns
# compared (default: every campaign of the dataset); FIT_EXCLUDE: campaigns left out of
# every fit (a dataset merged from several, compared on a campaign no fit has seen);
# TRANSPORT_MAX_EXACT: the scenarios' `rom.transport_max_exact` (a merged dataset may hold
# more distinct transport inputs than the default 10,000 solved exactly); TRANSPORT_W_STEP:
# the scenarios' `rom.transport_w_step` (0: the training inputs unbinned); OUTLET_SATURATION:
# the scenarios' `pbm.outlet_saturation` (default: the scenario default); STAY_PHASES: the
# slow-stay table `pbm.stay_phases` (default data/dem/stay-phases.toml; `none`: no reservoirs);
# TRANSPORT_EVERY_S: the scenarios' `pbm.transport_every_s` (default: every step);
# TRANSPORT_HOLD=1: the scenarios' `pbm.transport_hold = true` (with TRANSPORT_EVERY_S);
# RESIDENCE_FRACTION: the scenarios' `rom.transport_residence_fraction` (default 1).
# Prints a Markdown table (with, per window, the exit ages of its last 15 s: τ and σ²/τ², DEM
# beside PBM, the outlet fraction and the stream RSD) and, per campaign, the hold-up RMSE over the whole run relative
# to the DEM mean.
set -euo pipefail
cd "$(dirname "$0")/.."
CLOSURE=${1:-flux}
DATA=${2:-data/dem/full-blender.drds}
DEROM=${DEROM:-target/release/derom}
[ -x "$DEROM" ] || cargo build --release --quiet
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
CAMPAIGNS=${CAMPAIGNS:-$("$DEROM" info "$DATA" | sed -n 's/^campaign [0-9]* "\(.*\)": .*/\1/p')}
[ -n "$CAMPAIGNS" ] || { echo "no campaigns found in $DATA" >&2; exit 2; }
echo "| campaign | rpm | window (s) | DEM hold-up | PBM hold-up | error | DEM settled | DEM outlet RSD | PBM sampled RSD | PBM mean-field RSD | DEM τ (s) | PBM τ (s) | DEM σ²/τ² | PBM σ²/τ² | DEM outlet fraction | PBM outlet fraction | DEM stream RSD | PBM sampled stream RSD |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
for c in $CAMPAIGNS; do
    cat > "$TMP/$c.toml" <<TOML
description = "PBM against DEM campaign $c"
dem_schedule = "$c"
[rom]
dataset = "$(realpath "$DATA")"
active_fraction = 0.3
inputs = "${INPUTS:-history}"
$( [ -n "${TRANSPORT_MAX_EXACT:-}" ] && echo "transport_max_exact = $TRANSPORT_MAX_EXACT" )
$( [ -n "${TRANSPORT_W_STEP:-}" ] && echo "transport_w_step = $TRANSPORT_W_STEP" )
$( [ -n "${RESIDENCE_FRACTION:-}" ] && echo "transport_residence_fraction = $RESIDENCE_FRACTION" )
$( EX="${FIT_EXCLUDE:-}"; [ "${LOCO:-0}" = 1 ] && EX="$EX $c"
   [ -n "${EX// /}" ] && printf 'exclude_campaigns = [%s]\nallow_extrapolation = true' \
       "$(for e in $EX; do printf '"%s", ' "$e"; done | sed 's/, $//')" )
[pbm]
closure = "$CLOSURE"
$( [ -n "${OUTLET_SATURATION:-}" ] && echo "outlet_saturation = $OUTLET_SATURATION" )
$( [ -n "${TRANSPORT_EVERY_S:-}" ] && echo "transport_every_s = $TRANSPORT_EVERY_S" )
$( [ "${TRANSPORT_HOLD:-0}" = 1 ] && echo "transport_hold = true" )
$( SP=${STAY_PHASES:-data/dem/stay-phases.toml}; [ "$SP" != none ] && echo "stay_phases = \"$(realpath "$SP")\"" )
[reports]
outlet_rsd = true
compare_dem = true
TOML
    "$DEROM" run "$TMP/$c.toml" --no-plots --json -o "$TMP/out-$c" > "$TMP/$c.json"
    python3 - "$TMP/$c.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
fmt = lambda v: "–" if v is None else f"{v:.3f}"
f2 = lambda v: "–" if v is None else f"{v:.2f}"
se = lambda w: "" if w.get("dem_exit_sigma2_theta_se") is None else f" ± {w['dem_exit_sigma2_theta_se']:.3f}"
for r in d["runs"]:
    c = r["compare_dem"]
    for w in c["windows"]:
        print(f"| {c['campaign']} | {w['rpm']:.1f} | {max(w['t_start_s'], 0.0):.0f}–{w['t_end_s']:.0f} | "
              f"{w['dem_holdup']:.0f} | {w['pbm_holdup']:.0f} | {100 * w['rel_error']:+.1f} % | "
              f"{'yes' if w['dem_settled'] else 'no'} | {fmt(w['dem_outlet_slice_rsd'])} | "
              f"{fmt(w['pbm_outlet_rsd_sampled'])} | {fmt(w['pbm_outlet_rsd'])} | "
              f"{f2(w['dem_exit_tau_s'])} | {f2(w['pbm_exit_tau_s'])} | "
              f"{fmt(w['dem_exit_sigma2_theta'])}{se(w)} | {fmt(w['pbm_exit_sigma2_theta'])} | "
              f"{fmt(w['dem_outlet_fraction'])} | {fmt(w['pbm_outlet_fraction'])} | "
              f"{fmt(w['dem_stream_rsd'])} | {fmt(w['pbm_stream_rsd_sampled'])} |")
    h = c["holdup_particles"]
    print(f"| {c['campaign']} | whole run | RMSE | {h['dem_mean']:.0f} (mean) | "
          f"{h['pbm_mean']:.0f} (mean) | {100 * h['rmse'] / h['dem_mean']:.1f} % of the DEM mean | | | | | | | | | | | | |")
PY
done
