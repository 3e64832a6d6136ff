#!/usr/bin/env bash
# One device call of a sweep: `bash experiments/device_sweep.sh TAG SWEEP-ARGS...` runs
# `python -m mbrl_jax sweep SWEEP-ARGS --out /tmp/mbrl-TAG` until ~$LIMIT s (default 480) and stops at
# a committed checkpoint. The sweep directory stays in /tmp on the device, so the same command in the
# next call (while the machine is still warm) continues it. $OUT gets the sweep's results/ (summary.md,
# one figure per study, runs.tgz with every run's CSV: at most 7 files), refreshed while it runs, and
# TAG_log.txt.
set -u
tag=$1; shift
run=/tmp/mbrl-$tag
export PYTHONUNBUFFERED=1
copy() { cp -f "$run"/results/* "$OUT"/ 2>/dev/null; }
( while sleep 20; do copy; done ) &
python -m mbrl_jax sweep "$@" --out "$run" --time-limit "${LIMIT:-480}" 2>&1 \
  | grep -vE "Warning|warn|settotalmass" | tee -a "$OUT/${tag}_log.txt"
kill %1; copy
[ -f "$run/finished" ] && echo "sweep $tag: finished" || echo "sweep $tag: not finished; run the same command again"
