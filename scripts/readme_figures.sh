#!/usr/bin/env bash
# Re-measure the figures that rest on the stored datasets: every command below is the one the
# page holding the figure names, its output saved under out/figures/NAME.txt with its wall
# time. out/figures/times.tsv lists, per command, its name, wall time, the page that holds
# its figures and the command line:
#   README.md             the results table (PBM hold-up against the DEM), the plots
#   docs/results.md       cross-validation tables, scenario results, the RTD study
#   docs/method.md        the capacity closure on the default scenario
#   docs/benchmarks.md    the work-precision table of the PBM integrators
#   docs/transport.md     the DEM's settled levels (its other tables: scripts/compare_campaigns.sh)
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
# The page that holds the figures of the commands that follow.
DOC=README.md

fig() {
    local name=$1
    shift
    [[ $name =~ $PAT ]] || return 0
    local t0 t1
    t0=$(date +%s.%N)
    "$@" > "$OUT/$name.txt" 2> "$OUT/$name.err" || echo "FAILED: $name" >&2
    t1=$(date +%s.%N)
    printf '%s\t%.2f s\t%s\t%s\n' "$name" "$(echo "$t1 - $t0" | bc)" "$DOC" "$*" \
        | tee -a "$OUT/times.tsv"
}

rm -rf .derom-cache
# The DEM's settled hold-up per level: README.md's results table and docs/transport.md.
DOC="README.md, docs/transport.md"
fig levels-full-blender $D dem levels data/dem/full-blender.drds
DOC=docs/results.md
for s in default step-250-to-100 ramp noisy-feed stiff-extreme uncertainty compare-dem-a rtd-study; do
    fig "run-$s" $D run "scenarios/$s.toml"
done
# The default scenario again, ROM cached: the "total" time of a cached run.
fig run-default-cached $D run scenarios/default.toml
# The PBM at the DEM's settled levels (after the default run, which makes the first fit):
# README.md's results table and docs/transport.md.
DOC="README.md, docs/transport.md"
fig run-settled-levels $D run scenarios/settled-levels.toml
# The capacity closure on the default scenario.
DOC="docs/method.md, docs/results.md"
mkdir -p out/figures/scenarios
sed 's/^\[pbm\]/[pbm]\ncapacity = true/' scenarios/default.toml \
    | sed "s#\.\./data/#$PWD/data/#" > out/figures/scenarios/default-capacity.toml
fig run-default-capacity $D run out/figures/scenarios/default-capacity.toml -o out/default-capacity --json --no-plots
DOC=docs/benchmarks.md
fig work-precision $D bench integrators scenarios/step-250-to-100.toml --meshes 6,24 --t-end 20
DOC=docs/results.md
for c in 1 2; do
    fig "validate-periodic-case$c" $D validate "data/dem/periodic-case$c.drds"
done
fig validate-periodic-case1-by-segment $D validate data/dem/periodic-case1.drds --by-segment --inputs history
fig validate-periodic-case1-per-score $D validate data/dem/periodic-case1.drds --inputs history --grouping per-score
fig validate-full-blender-paper $D validate data/dem/full-blender.drds --inputs paper
fig validate-full-blender-history $D validate data/dem/full-blender.drds --inputs history
# Commands of README.md's command list, run once on the stored data.
DOC="README.md (commands)"
fig compare-periodic-case1 $D compare data/dem/periodic-case1.drds --at 5:1.0
fig tradeoff-periodic-case2 $D tradeoff data/dem/periodic-case2.drds --variance 0.8,0.95
fig export-periodic-case1 $D export data/dem/periodic-case1.drds --format csv -o out/export-periodic-case1
# The plots shown in README.md (docs/img/), from the runs named beside them there.
if [[ "run-default" =~ $PAT ]]; then
    for f in holdup rpm outlet_flow outlet_rsd rtd velocity_ux; do cp out/default/$f.png docs/img/; done
fi
[[ "run-noisy-feed" =~ $PAT ]] && cp out/noisy-feed/outlet_composition.png docs/img/
[[ "run-uncertainty" =~ $PAT ]] && cp out/uncertainty/uncertainty_holdup.png docs/img/
[[ "run-compare-dem-a" =~ $PAT ]] && cp out/compare-dem-a/compare_dem_holdup.png docs/img/
true
