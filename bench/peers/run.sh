#!/usr/bin/env bash
# Benchmark derom against SMT, scikit-learn and PyKrige (see bench/peers/README.md).
#   bash bench/peers/run.sh           full run (both datasets, all samples and ~600)
#   bash bench/peers/run.sh --quick   smoke run (100-sample subsamples, 5 s limits; < 2 min)
# Extra arguments go to peers.py bench (e.g. --tools sklearn-gpr --limit-s 60).
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
cd "$ROOT"
VENV="$HERE/.venv"            # gitignored (/bench/peers/.venv); never commit it
WORK="$ROOT/out/peers"        # exports, subsample datasets, worker outputs, results (gitignored /out)
start=$(date +%s)

if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
stamp="$VENV/.requirements.sha256"
want="$(sha256sum "$HERE/requirements.txt" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$VENV/bin/pip" install --quiet --disable-pip-version-check -r "$HERE/requirements.txt"
  echo "$want" > "$stamp"
fi

cargo build --release --quiet
DEROM="$ROOT/target/release/derom"

mkdir -p "$WORK/export"
for ds in periodic-case2 full-blender; do
  "$DEROM" export "data/dem/$ds.drds" --format csv -o "$WORK/export/$ds"
done

"$VENV/bin/python" "$HERE/peers.py" bench --derom "$DEROM" --export-dir "$WORK/export" \
  --work "$WORK" "$@"
echo "run.sh: total wall time $(( $(date +%s) - start )) s"
