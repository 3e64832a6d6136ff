#!/usr/bin/env bash
# The paper preset over 3 seeds (or $SEEDS) in one program on the device; extra arguments go to the
# sweep (e.g. --set env.ls_iterations=4). Results as in device_sweep.sh, under TAG (default paper).
exec bash "$(dirname "$0")/device_sweep.sh" "${TAG:-paper}" --preset paper --seeds ${SEEDS:-0 1 2} "$@"
