#!/usr/bin/env bash
# Compress a running campaign's dump frames in place (gzip, same file names: the ingest
# detects gzip by its magic bytes), so raw dumps stay a fraction of their text size on disk.
#
#   nohup scenarios/dem/compress_dumps.sh /work/dem_runs/NAME > NAME/compress.log 2>&1 &
#
# Every 60 s, every frame file not modified in the last minute and not yet gzip is
# compressed to a temporary sibling and renamed over the original (a frame is never seen
# half-written). Stops when the campaign's exit_code file exists and nothing is left.
set -uo pipefail
RUN=${1:?usage: compress_dumps.sh RUN_DIR}
while true; do
    n=0
    while IFS= read -r -d '' f; do
        if [ "$(head -c 2 "$f" | od -An -tx1 | tr -d ' ')" = "1f8b" ]; then
            continue
        fi
        nice -n 19 gzip -1 -c "$f" > "$f.gz.tmp" && mv "$f.gz.tmp" "$f" && n=$((n + 1))
    done < <(find "$RUN/dump" -maxdepth 1 -name '*.dump' -mmin +1 -print0 2>/dev/null)
    [ "$n" -gt 0 ] && echo "$(date -u +%FT%TZ) compressed $n frames; dump $(du -sh "$RUN/dump" | cut -f1)"
    if [ -f "$RUN/exit_code" ] && [ "$n" = 0 ]; then
        break
    fi
    sleep 60
done
