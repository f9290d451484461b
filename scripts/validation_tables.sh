#!/usr/bin/env bash
# The ROM's cross-validated errors beside their noise floor, every stored dataset and
# scheme, into docs/validation.md (regenerated whole).
#
#   scripts/validation_tables.sh [DATASET...]      (default: data/dem/*.drds)
#
# Runs `derom validate --inputs history --json` per dataset with `--by kfold` (10 folds,
# seed 1), `--by segment` and, where the dataset holds more than one campaign,
# `--by campaign`; the JSON of each run is kept under out/validation/. IMPUTATION=low-rank
# fills masked entries by low-rank imputation instead of the cell mean and writes
# docs/validation-low-rank.md instead; SCHEMES="kfold" limits the schemes; DOC_ONLY=1
# rewrites the page from the JSON already there.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${DEROM:-target/release/derom}
[ -x "$BIN" ] || cargo build --release
IMP=${IMPUTATION:-cell-mean}
OUT=out/validation/$IMP
DOC=docs/validation.md
[ "$IMP" = cell-mean ] || DOC=docs/validation-$IMP.md
mkdir -p "$OUT"
DS=("$@")
[ ${#DS[@]} -gt 0 ] || DS=(data/dem/*.drds)
for d in "${DS[@]}"; do
    [ "${DOC_ONLY:-0}" = 1 ] && break
    name=$(basename "$d" .drds)
    read -r -a schemes <<< "${SCHEMES:-kfold segment campaign}"
    if [ "$("$BIN" info "$d" | grep -c '^campaign ')" -le 1 ]; then
        schemes=("${schemes[@]/campaign}")
    fi
    for s in "${schemes[@]}"; do
        [ -n "$s" ] || continue
        t0=$(date +%s.%N)
        "$BIN" validate "$d" --inputs history --imputation "$IMP" --by "$s" --json \
            > "$OUT/$name.$s.json"
        echo "$name $s: $(echo "$(date +%s.%N) - $t0" | bc) s" >&2
    done
done
python3 - "$OUT" "$IMP" "${DS[@]}" > "$DOC" <<'PY'
import json, os, subprocess, sys, datetime
out, imp, ds = sys.argv[1], sys.argv[2], sys.argv[3:]
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
print("# ROM cross-validation against the noise floor\n")
print(f"Measured by `scripts/validation_tables.sh` ({datetime.date.today()}, commit {commit}; "
      f"inputs `history`, Savitzky-Golay 7,2, PCA 95 %, imputation `{imp}`). PMSE in % (about the mean / raw, "
      "see `rom/src/cv.rs`); floor: the PMSE the targets' own sampling noise gives "
      "(`rom/src/noise.rs`); excess = PMSE - floor (about the mean); explained = "
      "1 - excess / (100 - floor). Paper: Rogers et al. (2014), Tables 2-4 (10-fold).\n")
for d in ds:
    name = os.path.basename(d)[:-5]
    for s in ["kfold", "segment", "campaign"]:
        p = f"{out}/{name}.{s}.json"
        if not os.path.exists(p):
            continue
        v = json.load(open(p))
        paper = (v.get("paper") or {}).get("pmse_pct", {})
        for r in v["reports"]:
            print(f"## {name}, {r['scheme']} ({r['n_folds']} folds, components {r['n_components']}, {r['wall_s']:.0f} s)\n")
            print("| quantity | PMSE mean | PMSE raw | floor mean | floor raw | excess | explained | paper |")
            print("|---|---|---|---|---|---|---|---|")
            f = lambda x, n=2: "-" if x is None else f"{x:.{n}f}"
            for e in r["errors"]:
                print(f"| {e['name']} | {f(e['pmse_mean_pct'])} | {f(e['pmse_raw_pct'])} | "
                      f"{f(e.get('floor_mean_pct'))} | {f(e.get('floor_raw_pct'))} | "
                      f"{f(e.get('excess_mean_pct'))} | {f(e.get('explained_share'), 3)} | "
                      f"{paper.get(e['name'], '-')} |")
            print()
PY
echo "wrote $DOC" >&2
