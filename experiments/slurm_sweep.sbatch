#!/usr/bin/env bash
# One sweep over N nodes x G GPUs, one process per GPU (JAX's recommendation for GPUs):
#   sbatch --nodes=2 --gpus-per-node=4 experiments/slurm_sweep.sbatch --preset paper --studies all \
#     --seeds 0 1 2 3 4 --out /shared/runs/ablations
# `--distributed` without an address lets jax.distributed.initialize() read SLURM's variables
# (coordinator: the first node; process id: SLURM_PROCID). OUT must be on a file system every node
# sees (Orbax writes each process's shards there and commits a step once all have written); only
# process 0 writes results/. Resubmitting the same job continues the sweep from the newest step that
# every process committed. For one process per node (all its GPUs local), set --ntasks-per-node=1
# and --gpus-per-task to the node's GPUs.
#SBATCH --job-name=mbrl-jax-sweep
#SBATCH --ntasks-per-node=4
#SBATCH --gpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --output=%x-%j.log
set -eu
cd "${SLURM_SUBMIT_DIR:-.}"
export NCCL_NVLS_ENABLE=0  # NVLink multicast off (the device machines' KINDS.md)
srun --kill-on-bad-exit=1 .venv/bin/python -m mbrl_jax sweep "$@" --distributed
