#!/usr/bin/env bash
# N processes of one sweep on this machine (jax.distributed over localhost, one JAX CPU device each
# unless XLA_FLAGS says otherwise): bash experiments/local_sweep.sh N SWEEP-ARGS...
# e.g.  bash experiments/local_sweep.sh 2 --seeds 0 1 2 3 --out runs/sw2
# Each process's output goes to OUT.process_I.log (beside OUT); process 0 writes OUT/results. The exit status is
# the first non-zero one. The same command continues a cut sweep (docs/SWEEPS.md). ONE_GPU_EACH=1
# gives process I the GPU I alone (CUDA_VISIBLE_DEVICES), one process per GPU.
set -u
n=${1:?usage: local_sweep.sh NUM_PROCESSES SWEEP-ARGS... (with --out DIR)}; shift
out=""; prev=""
for a in "$@"; do [ "$prev" = "--out" ] && out=$a; case $a in --out=*) out=${a#--out=} ;; esac; prev=$a; done
[ -n "$out" ] || { echo "local_sweep.sh: give --out DIR" >&2; exit 2; }
out=${out%/}
mkdir -p "$(dirname "$out")"
port=${PORT:-$(python3 -c 'import socket; s = socket.socket(); s.bind(("localhost", 0)); print(s.getsockname()[1])')}
python=${PYTHON:-$(dirname "$0")/../.venv/bin/python}
pids=()
for ((i = 0; i < n; i++)); do
  gpu=(); [ "${ONE_GPU_EACH:-0}" = 1 ] && gpu=(env CUDA_VISIBLE_DEVICES="$i")
  "${gpu[@]}" "$python" -m mbrl_jax sweep "$@" --distributed --coordinator "localhost:$port" --num-processes "$n" \
    --process-id "$i" > "$out.process_$i.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || { rc=$?; [ "$status" -eq 0 ] && status=$rc; }; done
tail -n 3 "$out.process_0.log"
exit "$status"
