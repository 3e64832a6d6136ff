#!/usr/bin/env bash
# The simulator options of mbrl_jax/envs against the defaults, in one device call (issue: the
# simulator layer): the paper preset over seeds 3 4 5 as one program with the defaults, then with line
# search 4, tolerance 1e-5 and the unrolled Cholesky. Each is a sweep (resumable with the same
# command); $OUT gets each one's summary.md (stage times per iteration, returns per seed) as
# default_summary.md / options_summary.md and env_options_log.txt.
set -u
export PYTHONUNBUFFERED=1
seeds=${SEEDS:-3 4 5}
for name in default options; do
  set_args=(); [ "$name" = options ] && set_args=(--set env.ls_iterations=4 env.solver_tolerance=1e-5 env.small_linalg=true)
  python -m mbrl_jax sweep --preset paper --seeds $seeds --out "/tmp/mbrl-env-$name" "${set_args[@]}" \
    --time-limit "${LIMIT:-250}" 2>&1 | grep -vE "Warning|warn|settotalmass" | sed "s/^/[$name] /" \
    | tee -a "$OUT/env_options_log.txt"
  cp -f "/tmp/mbrl-env-$name/results/summary.md" "$OUT/${name}_summary.md" 2>/dev/null
done
