#!/usr/bin/env bash
# The Kriging solver's rank chosen by cross-validation: 10-fold `derom validate` of the
# full blender (history inputs, seed 1) with the exact solve and with the `auto` solver's
# low-rank approximation at several ranks, PMSE and wall time side by side, plus the fit
# alone (`derom fit`) per setting; into docs/solver-choice.md (regenerated whole).
#
#   scripts/solver_choice.sh [DATASET]        (default: data/dem/full-blender.drds)
#
# RANKS="400 700 1000 1500" sets the ranks; the JSON of each run is kept under
# out/solver-choice/. DOC_ONLY=1 rewrites the page from the JSON already there.
# Then the transport fields (what the PBM integrates): `derom fit --transport-max-exact 0
# --transport-rank M` (low-rank transport at M basis samples) at PBM_RANKS="700 1000 2000"
# against the default (transport exact), the velocity fields at the default rank,
# each model run through scenarios/settled-levels.toml, hold-up per level beside
# the DEM's settled hold-up (`derom dem levels`). CONDITIONS="..." describes the load for
# the page (default "nothing else running").
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${DEROM:-target/release/derom}
[ -x "$BIN" ] || cargo build --release
DS=${1:-data/dem/full-blender.drds}
OUT=out/solver-choice
mkdir -p "$OUT"
read -r -a ranks <<< "${RANKS:-400 700 1000 1500}"
configs=(exact "${ranks[@]}")
if [ "${DOC_ONLY:-0}" != 1 ]; then
    for c in "${configs[@]}"; do
        if [ "$c" = exact ]; then args=(--solver exact); else args=(--solver auto --rank "$c"); fi
        t0=$(date +%s.%N)
        "$BIN" validate "$DS" --inputs history "${args[@]}" --json > "$OUT/$c.validate.json"
        t1=$(date +%s.%N)
        "$BIN" fit "$DS" --inputs history "${args[@]}" -o "$OUT/$c.drom" --json > "$OUT/$c.fit.json"
        t2=$(date +%s.%N)
        echo "{\"validate_s\": $(echo "$t1 - $t0" | bc), \"fit_wall_s\": $(echo "$t2 - $t1" | bc)}" > "$OUT/$c.time.json"
        rm -f "$OUT/$c.drom"
        echo "$c: validate $(echo "$t1 - $t0" | bc) s, fit $(echo "$t2 - $t1" | bc) s" >&2
    done
fi
read -r -a pbm_ranks <<< "${PBM_RANKS:-700 1000 2000}"
pbm_configs=(exact "${pbm_ranks[@]}")
if [ "${DOC_ONLY:-0}" != 1 ]; then
    "$BIN" dem levels "$DS" --json > "$OUT/levels.json"
    for c in "${pbm_configs[@]}"; do
        if [ "$c" = exact ]; then args=(); else args=(--transport-max-exact 0 --transport-rank "$c"); fi
        t0=$(date +%s.%N)
        "$BIN" fit "$DS" --inputs history "${args[@]}" -o "$OUT/pbm-$c.drom" > /dev/null
        t1=$(date +%s.%N)
        sc=$OUT/pbm-$c.toml
        sed -e "s#^dataset = .*#model = \"$(realpath "$OUT/pbm-$c.drom")\"#" scenarios/settled-levels.toml > "$sc"
        printf '\n[feed]\nrate_per_s = 250.0\nfraction = 0.5\n' >> "$sc"
        "$BIN" run "$sc" --no-plots -o "$OUT/pbm-$c" | awk '/ rpm: hold-up /{sub(/:$/, "", $1); print $1, $4}' > "$OUT/pbm-$c.holdup"
        echo "{\"fit_wall_s\": $(echo "$t1 - $t0" | bc)}" > "$OUT/pbm-$c.time.json"
        rm -f "$OUT/pbm-$c.drom"
        echo "pbm $c: fit $(echo "$t1 - $t0" | bc) s" >&2
    done
fi
python3 - "$OUT" "$DS" "${pbm_configs[*]}" "${configs[@]}" > docs/solver-choice.md <<'PY'
import json, os, subprocess, sys, datetime
out, ds, pbm_configs, configs = sys.argv[1], sys.argv[2], sys.argv[3].split(), sys.argv[4:]
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
rows = {}
for c in configs:
    v = json.load(open(f"{out}/{c}.validate.json"))["reports"][0]
    f = json.load(open(f"{out}/{c}.fit.json"))
    t = json.load(open(f"{out}/{c}.time.json"))
    rows[c] = (v, f, t)
names = [e["name"] for e in rows[configs[0]][0]["errors"]]
print("# Kriging solver: the low-rank rank chosen by cross-validation\n")
print(f"Measured by `scripts/solver_choice.sh` ({datetime.date.today()}, commit {commit}) on "
      f"`{ds}`: `derom validate --inputs history --json` (10 folds, seed 1) and `derom fit` "
      "with `--solver exact` and with `--solver auto --rank M` (exact up to 2,000 samples per "
      "dense block, the low-rank DTC approximation with M basis samples beyond; the basis is "
      "every ⌈n/M⌉-th of the n distinct inputs plus every input carrying ⌈N/M⌉ samples or "
      "more). The transport fields are solved exactly in every column here (the default, "
      "`--transport-max-exact 10000`), so the fit times include them; the folds of "
      "`validate` fit no transport fields. PMSE in % about the mean "
      "(`rom/src/cv.rs`); Δ = PMSE − exact PMSE, in points. Times are wall seconds on this "
      f"2-core machine, release build, {os.environ.get('CONDITIONS', 'nothing else running')}.\n")
head = "| quantity | " + " | ".join(("exact" if c == "exact" else f"rank {c}") for c in configs) + " |"
print(head)
print("|" + "---|" * (len(configs) + 1))
for i, n in enumerate(names):
    ex = rows["exact"][0]["errors"][i]["pmse_mean_pct"] if "exact" in rows else None
    cells = []
    for c in configs:
        p = rows[c][0]["errors"][i]["pmse_mean_pct"]
        cells.append(f"{p:.2f}" if c == "exact" or ex is None else f"{p:.2f} ({p - ex:+.2f})")
    print(f"| {n} | " + " | ".join(cells) + " |")
print("| 10-fold CV, wall s | " + " | ".join(f"{rows[c][2]['validate_s']:.1f}" for c in configs) + " |")
print("| fit, s (`fit_s`) | " + " | ".join(f"{rows[c][1]['fit_s']:.2f}" for c in configs) + " |")
print("| fit command, wall s | " + " | ".join(f"{rows[c][2]['fit_wall_s']:.2f}" for c in configs) + " |")

levels = json.load(open(f"{out}/levels.json"))
hold = {c: [l.split() for l in open(f"{out}/pbm-{c}.holdup")] for c in pbm_configs}
print("\n## The transport fields: PBM hold-up against the DEM\n")
print("`derom fit --inputs history` with the transport fields exact (the default) and "
      "low-rank (`--transport-max-exact 0 --transport-rank M`, M basis samples), the velocity "
      "fields at the default rank, each model run through `scenarios/settled-levels.toml` "
      "(constant rpm from empty, 400 s; with `[feed] rate_per_s = 250.0, fraction = 0.5` "
      "added, since a model file records no feed): settled PBM hold-up (particles) against the DEM's "
      "settled hold-up (`derom dem levels`, mean over the settled segments at that rpm); in "
      "brackets the difference from the DEM in %.\n")
print("| rpm | DEM | " + " | ".join(("transport exact" if c == "exact" else f"rank {c}") for c in pbm_configs) + " |")
print("|" + "---|" * (len(pbm_configs) + 2))
errs = {c: [] for c in pbm_configs}
for i, (rpm, _) in enumerate(hold[pbm_configs[0]]):
    r = float(rpm)
    dem = [l["holdup_mean"] for l in levels if l["settled"] and abs(l["rpm"] - r) < 0.01]
    dem = sum(dem) / len(dem) if dem else None
    cells = []
    for c in pbm_configs:
        h = float(hold[c][i][1])
        if dem:
            e = 100.0 * (h - dem) / dem
            errs[c].append(abs(e))
            cells.append(f"{h:.0f} ({e:+.1f} %)")
        else:
            cells.append(f"{h:.0f}")
    print(f"| {r:g} | " + (f"{dem:.0f}" if dem else "–") + " | " + " | ".join(cells) + " |")
print("| mean abs. difference | | " + " | ".join(f"{sum(errs[c]) / max(len(errs[c]), 1):.1f} %" for c in pbm_configs) + " |")
print("| fit command, wall s | | " + " | ".join(f"{json.load(open(f'{out}/pbm-{c}.time.json'))['fit_wall_s']:.1f}" for c in pbm_configs) + " |")
PY
echo "wrote docs/solver-choice.md" >&2
