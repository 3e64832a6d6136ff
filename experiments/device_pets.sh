#!/usr/bin/env bash
# The pets preset over 5 seeds in one program on the device (issue: PETS-class control), then the CEM
# speed rows of `bench.py --only cem` if the call has time left. One call runs the sweep until ~$LIMIT s
# (default 430); the same command in the next call (machine still warm) continues it. Results as in
# device_sweep.sh under the tag pets, and cem_bench.txt. Extra arguments go to the sweep.
set -u
start=$(date +%s)
LIMIT=${LIMIT:-430} bash "$(dirname "$0")/device_sweep.sh" pets --preset pets --seeds ${SEEDS:-0 1 2 3 4} "$@"
left=$(( ${CALL_S:-560} - ($(date +%s) - start) ))
if [ "$left" -gt 40 ] && [ ! -s "$OUT/cem_bench.txt" ]; then
  timeout "$left" python experiments/bench.py --only cem 2>&1 | grep -vE "Warning|warn|settotalmass" > "$OUT/cem_bench.txt"
fi
