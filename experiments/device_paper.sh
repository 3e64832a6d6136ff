#!/usr/bin/env bash
# The paper preset over 3 seeds (or $SEEDS) on the device; extra arguments go to run_seeds.py. Results
# land in $OUT as $TAG.tgz (summary.md, per-seed CSVs, the figure) and $TAG_log.txt, refreshed while it
# runs, so a run cut by the device's time limit still returns its finished iterations.
set -u
tag=${TAG:-paper}; out=/tmp/$tag-$$; mkdir -p "$out"
pack() { (cd "$out" && tar czf "$OUT/$tag.tgz" --ignore-failed-read summary.md ./*.csv ./*.png 2>/dev/null); }
( while sleep 10; do pack; done ) &
python experiments/run_seeds.py --preset paper --seeds ${SEEDS:-0 1 2} --out "$out" "$@" 2>&1 \
  | grep -vE "Warning|warn|settotalmass" | tee "$OUT/${tag}_log.txt"
kill %1; pack
