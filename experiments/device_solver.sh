#!/usr/bin/env bash
# MJX solver settings on the device (docs/BENCHMARKS.md, session 4): per-variant step time and kernel
# trace at the paper run's batch (3 seeds x 10 envs), then the paper preset over 3 seeds with the
# faster of the two candidate settings (line search 4 and tolerance 1e-5, with or without the
# unrolled Cholesky), via device_paper.sh.
set -u
timeout 200 python experiments/trace_mjx.py --batch 30 --steps 100 --trace --top 12 --variants \
  default ls=4,tol=1e-5 ls=4,tol=1e-5,small-linalg ${EXTRA_VARIANTS:-} 2>&1 | grep -vE "Warn|warn|settotalmass|^$" | tee "$OUT/trace.txt"
ms() { awk -v v="$1" '$1 == v {print $3}' "$OUT/trace.txt"; }
a=$(ms ls=4,tol=1e-5); b=$(ms ls=4,tol=1e-5,small-linalg)
set -- env.ls_iterations=4 env.solver_tolerance=1e-5
if [ -n "$b" ] && awk -v a="${a:-1e9}" -v b="$b" 'BEGIN {exit !(b < a)}'; then set -- "$@" env.small_linalg=true; fi
echo "paper run with: $*" | tee -a "$OUT/trace.txt"
TAG=${TAG:-solver} bash experiments/device_paper.sh --set planner.unroll=15 "$@"
