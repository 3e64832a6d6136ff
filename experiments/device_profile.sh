#!/usr/bin/env bash
# The GPU profile behind docs/BENCHMARKS.md's "where the MPC step's time goes" (run on the device).
# Each line: component, batch, ms per control step; see experiments/profile_mpc.py.
set -u
P="python experiments/profile_mpc.py --steps 100"
t() { timeout "$1" "${@:2}" 2>&1 | grep -E "^(env|plan|mpc) |Error|error:" ; }
t 100 $P --batches 1 --only env mpc --ls-iterations 50
t 100 $P --batches 1 30 --ls-iterations 8 --unroll 15 --only env mpc
t 60 $P --batches 30 --only mpc --ls-iterations 50
XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL t 60 $P --batches 1 --ls-iterations 8 --only env
# bfloat16 predictions (added after the rows above were recorded)
t 120 $P --batches 1 1024 --steps 20 --unroll 15 --only mpc
t 120 $P --batches 1 1024 --steps 20 --unroll 15 --only mpc --predict-dtype bfloat16
