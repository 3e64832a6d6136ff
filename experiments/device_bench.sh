#!/usr/bin/env bash
# `make bench` on the device, plus the training-step profile; then the 3-seed paper run with what is
# left of the call when PAPER_S (seconds) is set (run from the repository root on the device; results land in $OUT).
set -u
timeout 80 python experiments/profile_mpc.py --only train 2>&1 | grep "^train" | tee "$OUT/train_profile.txt"
timeout 300 python experiments/bench.py --sizes gpu --skip-start --write 2>&1 | grep -E "^\||^###|^jax" | tee "$OUT/bench.txt"
cp docs/BENCHMARKS.md "$OUT/"
[ -n "${PAPER_S:-}" ] && timeout "$PAPER_S" bash experiments/device_paper.sh --set planner.unroll=15
