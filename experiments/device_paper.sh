#!/usr/bin/env bash
# The paper preset over 3 seeds (or $SEEDS) on the device; copies the table to $OUT while it runs, so a run cut
# by the device's time limit still returns its finished iterations.
set -u
out=/tmp/paper-$$; mkdir -p "$out"
( while sleep 10; do cp "$out"/summary.md "$out"/*.csv "$OUT"/ 2>/dev/null; done ) &
python experiments/run_seeds.py --preset paper --seeds ${SEEDS:-0 1 2} --out "$out" "$@" 2>&1 \
  | grep -vE "Warning|warn|settotalmass" | tee "$OUT/paper_log.txt"
cp "$out"/summary.md "$out"/*.csv "$out"/*.png "$OUT"/ 2>/dev/null; kill %1
