#!/usr/bin/env bash
# Run every scenario with two derom binaries and compare their report.json numbers.
#
#   scripts/diff_reports.sh BEFORE_BIN [AFTER_BIN] [SCENARIO...]
#
# AFTER_BIN defaults to target/release/derom; scenarios default to scenarios/*.toml. Each
# binary writes to its own folder under ${DIFF_OUT:-out/diff_reports}/{before,after}/NAME
# (plots off); COMPARE_ONLY=1 compares the reports already there. Numbers are compared leaf
# by leaf (the same JSON path in both reports); timings (`timing_s`, `*wall_s`, `load_s`,
# `fit_s`: `skip` below, plus the regex alternatives in ${SKIP_EXTRA}, e.g. '|field_reuses$') are skipped; round-off measures (mass-balance and continuity
# defects, `absolute` below) and values below 1e-12 in magnitude are compared absolutely. Prints, per scenario,
# the number of numeric leaves, the largest relative difference and its path, and the
# leaves present in only one report; exits 1 if any difference exceeds ${TOL:-1e-7} (a refit
# whose small dense solves changed at 1e-13 moves tail moments of the RTD by ~1e-8).
set -uo pipefail
cd "$(dirname "$0")/.."
BEFORE=${1:?usage: scripts/diff_reports.sh BEFORE_BIN [AFTER_BIN] [SCENARIO...]}
AFTER=${2:-target/release/derom}
shift $(( $# >= 2 ? 2 : 1 ))
SCEN=("$@")
[ ${#SCEN[@]} -gt 0 ] || SCEN=(scenarios/*.toml)
OUT=${DIFF_OUT:-out/diff_reports}
mkdir -p "$OUT/before" "$OUT/after"
for s in "${SCEN[@]}"; do
    [ "${COMPARE_ONLY:-0}" = 1 ] && break
    name=$(basename "$s" .toml)
    for side in before after; do
        bin=$BEFORE
        [ $side = after ] && bin=$AFTER
        t0=$(date +%s.%N)
        "$bin" run "$s" --json --no-plots -o "$OUT/$side/$name" > "$OUT/$side/$name.json" \
            2> "$OUT/$side/$name.err"
        echo "$side $name rc=$? wall=$(echo "$(date +%s.%N) - $t0" | bc) s" >&2
    done
done
python3 - "$OUT" "${TOL:-1e-7}" "${SCEN[@]}" <<'PY'
import json, math, os, re, sys
out, tol, scen = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
skip = re.compile(r'(timing_s\.|wall_s$|load_s$|fit_s$|elapsed|seconds$|cached$' + os.environ.get('SKIP_EXTRA', '') + r')')
absolute = re.compile(r'(mass_balance_rel_error|flux_defect_before|flux_defect_after)$')
def leaves(v, p=''):
    if isinstance(v, dict):
        for k, x in v.items():
            yield from leaves(x, f'{p}.{k}')
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from leaves(x, f'{p}[{i}]')
    elif isinstance(v, (int, float)) and not isinstance(v, bool):
        if not skip.search(p):
            yield p, float(v)
bad = 0
for s in scen:
    name = os.path.basename(s)[:-5]
    try:
        a = dict(leaves(json.load(open(f'{out}/before/{name}.json'))))
        b = dict(leaves(json.load(open(f'{out}/after/{name}.json'))))
    except Exception as e:
        print(f'{name}: no report to compare ({e})')
        bad += 1
        continue
    worst, where = 0.0, '-'
    for k in a.keys() & b.keys():
        x, y = a[k], b[k]
        if math.isnan(x) and math.isnan(y):
            continue
        scale = max(abs(x), abs(y))
        rel = scale >= 1e-12 and not absolute.search(k)
        d = 0.0 if x == y else abs(x - y) / scale if rel else abs(x - y)
        if d > worst:
            worst, where = d, k
    only = sorted(a.keys() ^ b.keys())
    print(f'{name}: {len(a.keys() & b.keys())} numbers, max rel diff {worst:.3g} at {where}; '
          f'only in one: {len(only)} {only[:3]}')
    bad += worst > tol
sys.exit(1 if bad else 0)
PY
