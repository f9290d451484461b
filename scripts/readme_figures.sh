#!/usr/bin/env bash
# Re-measure the README's figures that rest on the stored datasets: every command below is
# the one the README names, its output saved under out/figures/NAME.txt with its wall time.
#   bash scripts/readme_figures.sh            all of them (about 10 min on 2 cores)
#   bash scripts/readme_figures.sh validate   only the names matching a pattern
# The ROM cache is cleared first, so the default run includes the first fit.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
OUT=out/figures
mkdir -p "$OUT"
# A copy of the binary, so that a rebuild elsewhere cannot change it midway.
cp "${CARGO_TARGET_DIR:-target}/release/derom" "$OUT/derom"
D=$OUT/derom
PAT=${1:-.}

fig() {
    local name=$1
    shift
    [[ $name =~ $PAT ]] || return 0
    local t0 t1
    t0=$(date +%s.%N)
    "$@" > "$OUT/$name.txt" 2> "$OUT/$name.err" || echo "FAILED: $name" >&2
    t1=$(date +%s.%N)
    printf '%s\t%.2f s\t%s\n' "$name" "$(echo "$t1 - $t0" | bc)" "$*" | tee -a "$OUT/times.tsv"
}

rm -rf .derom-cache
fig levels-full-blender $D dem levels data/dem/full-blender.drds
for s in default step-250-to-100 ramp noisy-feed stiff-extreme uncertainty compare-dem-a rtd-study; do
    fig "run-$s" $D run "scenarios/$s.toml"
done
# The default scenario again, ROM cached: the "total" time of a cached run.
fig run-default-cached $D run scenarios/default.toml
# The capacity closure on the default scenario.
mkdir -p out/figures/scenarios
sed 's/^\[pbm\]/[pbm]\ncapacity = true/' scenarios/default.toml \
    | sed "s#\.\./data/#$PWD/data/#" > out/figures/scenarios/default-capacity.toml
fig run-default-capacity $D run out/figures/scenarios/default-capacity.toml -o out/default-capacity --json --no-plots
fig work-precision $D bench integrators scenarios/step-250-to-100.toml --meshes 6,24 --t-end 20
for c in 1 2; do
    fig "validate-periodic-case$c" $D validate "data/dem/periodic-case$c.drds"
done
fig validate-periodic-case1-by-segment $D validate data/dem/periodic-case1.drds --by-segment --inputs history
fig validate-periodic-case1-per-score $D validate data/dem/periodic-case1.drds --inputs history --grouping per-score
fig validate-full-blender-paper $D validate data/dem/full-blender.drds --inputs paper
fig validate-full-blender-history $D validate data/dem/full-blender.drds --inputs history
fig compare-periodic-case1 $D compare data/dem/periodic-case1.drds --at 5:1.0
fig tradeoff-periodic-case2 $D tradeoff data/dem/periodic-case2.drds --variance 0.8,0.95
fig export-periodic-case1 $D export data/dem/periodic-case1.drds --format csv -o out/export-periodic-case1
# The README's plots (docs/img/), from the runs named beside them there.
if [[ "run-default" =~ $PAT ]]; then
    for f in holdup rpm outlet_flow outlet_rsd rtd velocity_ux; do cp out/default/$f.png docs/img/; done
fi
[[ "run-noisy-feed" =~ $PAT ]] && cp out/noisy-feed/outlet_composition.png docs/img/
[[ "run-uncertainty" =~ $PAT ]] && cp out/uncertainty/uncertainty_holdup.png docs/img/
true
