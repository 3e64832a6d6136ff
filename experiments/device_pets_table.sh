#!/usr/bin/env bash
# The planner / model table at equal real steps (50 k: 1 random + 49 MPC episodes of 1000 steps),
# 3 seeds each, on the device: RS + the paper's model, CEM + deterministic ensemble, iCEM + PE, MPPI + PE,
# oracle CEM. Each variant is one sweep (its seeds in one program) under /tmp/mbrl-table-NAME; the whole
# table takes several device calls: each call continues where the last stopped (time limit $LIMIT s,
# default 480) while the machine stays warm. $OUT gets table.tgz (every variant's results/ and CSVs)
# and table_log.txt.
set -u
limit=${LIMIT:-480}; start=$(date +%s)
export PYTHONUNBUFFERED=1
declare -A variants=(
  [rs-det]="planner=rs planner.num_candidates=1000 planner.horizon=15 dynamics.kind=det dynamics.hidden_sizes=[500,500] dynamics.ensemble_size=1 dynamics.num_elites=null dynamics.propagation=expectation dynamics.activation=relu dynamics.learning_rate=0.001 dynamics.weight_decay=0 planner.num_particles=1"
  [cem-det]="dynamics.kind=det dynamics.num_elites=null dynamics.propagation=expectation planner.num_particles=1"
  [icem-pe]="planner=icem planner.num_candidates=400 planner.iterations=3"
  [mppi-pe]="planner=mppi planner.iterations=5"
  [oracle-cem]="dynamics.kind=oracle planner.num_particles=1 dynamics.propagation=expectation planner.num_candidates=200 planner.iterations=3"
)
pack() { tar czf "$OUT/table.tgz" --ignore-failed-read -C /tmp $(cd /tmp && ls -d mbrl-table-*/results/summary.md mbrl-table-*/runs 2>/dev/null) 2>/dev/null; }
for name in rs-det cem-det icem-pe mppi-pe oracle-cem; do
  run=/tmp/mbrl-table-$name
  left=$(( limit - ($(date +%s) - start) ))
  [ "$left" -lt 60 ] && { echo "time limit: call again to continue with $name"; break; }
  [ -f "$run/finished" ] && continue
  python -m mbrl_jax sweep --preset pets --seeds ${SEEDS:-0 1 2} --out "$run" \
    --time-limit "$left" --set ${variants[$name]} 2>&1 | grep -vE "Warning|warn|settotalmass" \
    | sed "s/^/[$name] /" | tee -a "$OUT/table_log.txt"
  pack
done
pack
