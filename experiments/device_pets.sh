#!/usr/bin/env bash
# The pets preset over 5 seeds batched in one program on the device (issue: PETS-class control),
# then the CEM speed rows of `bench.py --only cem`. One device call runs the preset until ~$LIMIT s
# (default 430) and stops after a committed checkpoint; the run directory stays in /tmp on the device,
# so the same command in the next call (while the machine is still warm) resumes it. Results land in
# $OUT: $TAG.tgz (summary.md, per-seed CSVs), ${TAG}_log.txt (refreshed while it runs) and
# cem_bench.txt. Extra arguments go to run_seeds.py (e.g. --set planner.unroll=5).
set -u
tag=${TAG:-pets}; run=/tmp/mbrl-$tag; limit=${LIMIT:-430}; start=$(date +%s)
export PYTHONUNBUFFERED=1
resume=(); [ -d "$run/checkpoints" ] && resume=(--resume)
pack() { (cd "$run" 2>/dev/null && tar czf "$OUT/$tag.tgz" --ignore-failed-read summary.md ./*.csv ./*.png 2>/dev/null); }
( while sleep 15; do pack; done ) &
python experiments/run_seeds.py --preset pets --seeds ${SEEDS:-0 1 2 3 4} --out "$run" "${resume[@]}" \
  --time-limit "$limit" "$@" 2>&1 | grep -vE "Warning|warn|settotalmass" | tee -a "$OUT/${tag}_log.txt"
kill %1; pack
left=$(( ${CALL_S:-560} - ($(date +%s) - start) ))
if [ "$left" -gt 40 ] && [ ! -s "$OUT/cem_bench.txt" ]; then
  timeout "$left" python experiments/bench.py --only cem 2>&1 | grep -vE "Warning|warn|settotalmass" > "$OUT/cem_bench.txt"
fi
