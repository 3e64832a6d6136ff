#!/usr/bin/env bash
# The reference report's ablations at the paper preset over 5 seeds (issue: the study at GPU scale):
# target, aggregation, episode length 250/500/1000, H 1/5/10/15, K 100/300/500/1000 = 11 variants,
# 55 runs in 9 programs (the data-only variants packed into one). Each call runs ~$LIMIT s and the
# same command continues while the machine is warm; results as in device_sweep.sh.
exec bash "$(dirname "$0")/device_sweep.sh" ablations --preset paper --studies all --seeds ${SEEDS:-0 1 2 3 4} "$@"
