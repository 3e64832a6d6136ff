#!/usr/bin/env bash
# Issue "a sweep on several GPUs": the horizon study over 8 seeds at the paper preset (5 iterations)
# on 1, 2 and, where the host has them, 4 and 8 GPUs, through the same jax.sharding path; strong
# scaling, then weak with WEAK=1. $OUT gets scaling.md and scaling_log.txt. Leave NVLink multicast off
# (the device notes): NCCL_NVLS_ENABLE=0.
set -u
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
n=$(nvidia-smi -L | wc -l); gpus=(1); for g in 2 4 8; do [ "$g" -le "$n" ] && gpus+=("$g"); done
weak=(); [ "${WEAK:-0}" = 1 ] && weak=(--weak)
python experiments/scaling.py --gpus "${gpus[@]}" "${weak[@]}" --out /tmp/mbrl-scaling -- --preset paper \
  --studies horizon --seeds 0 1 2 3 4 5 6 7 --iterations "${ITERATIONS:-5}" 2>&1 \
  | grep -vE "Warning|warn|settotalmass" | tee -a "$OUT/scaling_log.txt"
cp -f /tmp/mbrl-scaling/scaling.md "$OUT/" 2>/dev/null
