#!/usr/bin/env bash
# The fit and the 10-fold CV of the stored full blender (release), and the time to read
# its dataset, with an earlier build beside this one when BEFORE_BIN is set: the two
# builds alternate, run by run, in this one script, so both see the same machine state.
#
#   scripts/bench_fit.sh [REPS]          (default 3)
#   BEFORE_BIN=path/to/derom scripts/bench_fit.sh 3
#
# Prints one line per run (wall and user seconds, peak RSS) and says whether the model
# files of the two builds are the same byte for byte. Nothing is written under docs/;
# docs/benchmarks.md quotes the output with the date and the machine's state.
set -euo pipefail
cd "$(dirname "$0")/.."
REPS=${1:-3}
cargo build --release --quiet
DS=data/dem/full-blender.drds
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
SIDES=(now)
[ -n "${BEFORE_BIN:-}" ] && SIDES=(before now)
bin_of() { if [ "$1" = before ]; then echo "$BEFORE_BIN"; else echo target/release/derom; fi; }
# The command's stdout goes to $OUT_TO (default /dev/null); the timing line is printed.
timed() {
    /usr/bin/time -o "$TMP/time" -f "%e s wall, %U s user, %M KB" "$@" > "${OUT_TO:-/dev/null}"
    cat "$TMP/time"
}
for i in $(seq "$REPS"); do
    for side in "${SIDES[@]}"; do
        b=$(bin_of "$side")
        echo "read    $side: $(timed "$b" info "$DS")"
        echo "fit     $side: $(timed "$b" fit "$DS" --inputs history -o "$TMP/$side.drom")"
    done
done
for i in $(seq "$REPS"); do
    for side in "${SIDES[@]}"; do
        echo "10-fold $side: $(OUT_TO="$TMP/$side.cv" timed "$(bin_of "$side")" validate "$DS" --inputs history)"
    done
done
if [ ${#SIDES[@]} = 2 ]; then
    if cmp -s "$TMP/before.drom" "$TMP/now.drom"; then
        echo "model files: the same byte for byte"
    else
        echo "model files: differ"
    fi
    # The tables without the header's own timing.
    for side in before now; do sed -E 's/, [0-9.]+ s$//' "$TMP/$side.cv" > "$TMP/$side.cv.cmp"; done
    if cmp -s "$TMP/before.cv.cmp" "$TMP/now.cv.cmp"; then
        echo "10-fold tables: the same"
    else
        echo "10-fold tables differ:"
        diff "$TMP/before.cv.cmp" "$TMP/now.cv.cmp" || true
    fi
fi
cat "$TMP/now.cv"
