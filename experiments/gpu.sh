#!/usr/bin/env bash
# The project's GPU entry point: `bash experiments/gpu.sh TASK [ARGS...]`, one device call per run
# (<= ~9 minutes; $LIMIT seconds of sweep time, default 480), at most 8 files under $OUT, refreshed
# while it runs. Every sweep task keeps its directory in /tmp/mbrl-TAG on the device and stops at a
# committed checkpoint, so the same command in the next call (the machine still warm) continues it.
# On the device, first: the line ../shared/device/fetch-wheels.sh prints (mujoco, mjx, brax wheels).
#
# Tasks (docs/RESULTS.md and docs/BENCHMARKS.md say what each produced, with card and date):
#   sweep TAG ARGS   any `python -m mbrl_jax sweep ARGS` (results/ and TAG_log.txt to $OUT)
#   pets             the pets preset, 5 seeds in one program; then the CEM bench rows if time is left
#   pets-table       the planner table at equal real steps (RS, CEM + det, iCEM + PE, MPPI + PE, oracle CEM)
#   paper            the paper preset over $SEEDS (default 0 1 2)
#   ablations        the report's five ablations at the paper preset over 5 seeds (55 runs, packed)
#   envs             every registered body at the paper and pets presets, 3 seeds each (env table)
#   mbmf             MB vs MB-MF vs MF over 3 seeds at brax's PPO scale ($STEPS PPO steps, default 20 M);
#                    its state comes back as $OUT/mbmf.tgz, and STATE=that file (carried) goes on from it
#   clone            RUN=DIR (a carried MB run: config.json, metrics.csv and its last checkpoint are
#                    enough): `mbmf RUN --stages distill ARGS` at the cpu MB-MF preset ($PRESET) into
#                    /tmp/mbrl-clone-$TAG, which comes back as $OUT/clone-$TAG.tgz (its labels/ included:
#                    `--labels-from` one goes on with more DAgger rounds)
#   controllers      RUN=DIR: the run's planner as a controller with every plan cold (the labeller of
#                    `distill.label_start=cold`), per clone_study.py's --expert-iterations/-candidates ARGS;
#                    $OUT/controllers-$TAG.csv gains a row per combination as it goes
#   mbpo             MBPO on HalfCheetah at the mbpo preset to 100 k real steps, $SEEDS (default 5) packed
#   env-options      MJX defaults against line search 4 + tolerance 1e-5, 3 seeds
#   solver           MJX step traces per solver setting, then a paper run at line search 4 + tolerance 1e-5
#   bench            make bench's GPU grid (and the training profile) into $OUT/bench.txt
#   profile          where an MPC control step goes (MJX step / planner) at 1, 30, 1024 envs
#   scaling          the sweep over 1, 2, 4, 8 GPUs (multi-GPU kinds), one process
#   processes        the same sweep over 1 -> N processes, one GPU each (multi-GPU kinds)
set -u
here=$(dirname "$0")
task=${1:?usage: gpu.sh TASK [ARGS...] (see the list at the top of this file)}; shift
export PYTHONUNBUFFERED=1
# line-buffered: a call cut by its time limit keeps every line logged before the cut
quiet() { grep --line-buffered -vE "Warning|warn|settotalmass"; }

sweep() {  # sweep TAG SWEEP-ARGS...: one call's worth of a resumable sweep
  local tag=$1; shift
  local run=/tmp/mbrl-$tag
  copy() { cp -f "$run"/results/* "$OUT"/ 2>/dev/null; }
  ( while sleep 20; do copy; done ) &
  local pid=$!
  python -m mbrl_jax sweep "$@" --out "$run" --time-limit "${LIMIT:-480}" 2>&1 | quiet | tee -a "$OUT/${tag}_log.txt"
  kill "$pid"; copy
  [ -f "$run/finished" ] && echo "sweep $tag: finished" || echo "sweep $tag: not finished; run the same command again"
}

case "$task" in
  sweep) sweep "$@" ;;
  paper) sweep "${TAG:-paper}" --preset paper --seeds ${SEEDS:-0 1 2} "$@" ;;
  ablations) sweep ablations --preset paper --studies all --seeds ${SEEDS:-0 1 2 3 4} "$@" ;;
  pets)
    start=$(date +%s)
    LIMIT=${LIMIT:-430} sweep pets --preset pets --seeds ${SEEDS:-0 1 2 3 4} "$@"
    left=$(( ${CALL_S:-560} - ($(date +%s) - start) ))
    if [ "$left" -gt 40 ] && [ ! -s "$OUT/cem_bench.txt" ]; then
      timeout "$left" python "$here/bench.py" --only cem 2>&1 | quiet > "$OUT/cem_bench.txt"
    fi ;;
  pets-table)
    limit=${LIMIT:-480}; start=$(date +%s)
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
      python -m mbrl_jax sweep --preset pets --seeds ${SEEDS:-0 1 2} --out "$run" --time-limit "$left" \
        --set ${variants[$name]} 2>&1 | quiet | sed "s/^/[$name] /" | tee -a "$OUT/table_log.txt"
      pack
    done ;;
  envs)
    limit=${LIMIT:-480}; start=$(date +%s)
    pack() { tar czf "$OUT/envs.tgz" --ignore-failed-read -C /tmp $(cd /tmp && ls -d mbrl-env-*/results 2>/dev/null) 2>/dev/null; }
    names=$(python -c "import mbrl_jax.envs as e; print(' '.join(e.REGISTRY))")
    for preset in ${PRESETS:-paper pets}; do
      for env in $names; do
        run=/tmp/mbrl-env-$env-$preset
        left=$(( limit - ($(date +%s) - start) ))
        [ "$left" -lt 60 ] && { echo "time limit: call again to continue with $env ($preset)"; break 2; }
        [ -f "$run/finished" ] && continue
        python -m mbrl_jax sweep "$env" --preset "$preset" --seeds ${SEEDS:-0 1 2} --out "$run" --time-limit "$left" \
          "$@" 2>&1 | quiet | sed "s/^/[$env $preset] /" | tee -a "$OUT/envs_log.txt"
        pack
      done
    done ;;
  mbmf)  # STATE=PATH: an earlier call's mbmf.tgz, carried into the working tree, to go on from
    mb=/tmp/mbrl-mb; out=/tmp/mbrl-mbmf
    # The study outlasts one session's device time, so each call returns its MB-MF stages in
    # $OUT/mbmf.tgz (~1 MB a seed). The MB sweep's checkpoints (tens of MB a seed: its data) do not fit
    # what comes back, so a fresh machine runs the sweep again first while a run has not distilled.
    # On another card its returns differ; a seed whose distillation committed goes on from the
    # expert it recorded (expert.json), and one not yet distilled is distilled from the new sweep's.
    if [ -n "${STATE:-}" ] && [ ! -d "$out" ]; then tar xzf "$STATE" -C /tmp || exit 1; fi
    mkdir -p "$out"
    pack() {  # the sweep's results apart: a sweep directory with them alone is refused as not empty
      # without the distillations' labels (~4 MB a seed at the paper preset, and floats hardly compress)
      tar czf "$OUT/mbmf.tgz.part" --exclude=labels -C /tmp mbrl-mbmf 2>/dev/null &&
        mv -f "$OUT/mbmf.tgz.part" "$OUT/mbmf.tgz" || rm -f "$OUT/mbmf.tgz.part"
      cp -f "$mb/results/summary.md" "$OUT/mb_summary.md" 2>/dev/null
      cp -f "$mb/results/runs.tgz" "$OUT/mb_runs.tgz" 2>/dev/null
    }
    # a TERM ends the loop between packs (wait is interruptible; a tar under way finishes first)
    ( trap exit TERM; while sleep 30 & wait $!; do pack; done ) &
    pid=$!
    start=$(date +%s)
    # Each run's stages go one at a time, a stage only where it fits in what is left of $LIMIT
    # (on an H100 distillation took ~50 s and PPO's 20 M steps 261 s, docs/RESULTS.md).
    left() { echo $(( ${LIMIT:-480} - ($(date +%s) - start) )); }
    # Once every run has distilled, the later stages read only what each run's expert.json recorded,
    # so the sweep is not run again (mbmf_seeds.py without its MB directory).
    distilled() { python "$here/mbmf_seeds.py" --runs 0 1 2 --out "$out" --undistilled > /dev/null; }
    # ARGS go to the sweep: other ones than the first call's change its plan, which it then refuses.
    { if distilled; then echo "mbmf: every run has distilled; the MB sweep is not needed"; expert=()
      else python -m mbrl_jax sweep --preset "${PRESET:-paper}" --seeds 0 1 2 --out "$mb" --time-limit "${LIMIT:-480}" "$@" &&
        [ -f "$mb/finished" ] && expert=("$mb/programs/baseline"); fi &&
      limit=$(left) && [ "$limit" -gt 0 ] &&
      python "$here/mbmf_seeds.py" "${expert[@]}" --runs 0 1 2 --preset "${PRESET:-paper}" \
        --timesteps "${STEPS:-20000000}" --out "$out" --stage-s ${STAGE_S:-distill=90 ppo=320 mf=300} --time-limit "$limit"
    } 2>&1 | quiet | tee -a "$OUT/mbmf_log.txt"
    kill "$pid"; wait "$pid" 2>/dev/null; pack
    if [ -f "$out/finished" ]; then echo "mbmf: finished"
    elif grep -q "'s mbmf exited" "$OUT/mbmf_log.txt"; then echo "mbmf: not finished: a run's mbmf failed (its error above)"
    else echo "mbmf: not finished; run the same command again"; fi | tee -a "$OUT/mbmf_log.txt" ;;
  clone)  # SIGTERM at $LIMIT stops it between relabelled chunks or DAgger rounds; labels/ keeps each round's data
    [ -f "${RUN:-}/config.json" ] || { echo "gpu.sh clone: RUN=an MB run directory in the working tree" >&2; exit 2; }
    tag=${TAG:-clone}; out=/tmp/mbrl-clone-$tag
    pack() { [ -d "$out" ] || return 0
      tar czf "$OUT/clone-$tag.tgz.part" -C /tmp "mbrl-clone-$tag" 2>/dev/null &&
        mv -f "$OUT/clone-$tag.tgz.part" "$OUT/clone-$tag.tgz" || rm -f "$OUT/clone-$tag.tgz.part"; }
    ( trap exit TERM; while sleep 30 & wait $!; do pack; done ) &
    pid=$!
    timeout --foreground -s TERM "${LIMIT:-500}" python -m mbrl_jax mbmf "$RUN" --preset "${PRESET:-cpu}" \
      --stages distill --out "$out" "$@" 2>&1 | quiet | tee -a "$OUT/clone-${tag}_log.txt"
    code=${PIPESTATUS[0]}
    kill "$pid"; wait "$pid" 2>/dev/null; pack
    if [ "$code" = 0 ]; then echo "clone $tag: finished"
    else echo "clone $tag: not finished (exit $code); its labels/ go on with --labels-from"; fi | tee -a "$OUT/clone-${tag}_log.txt"
    exit "$code" ;;
  controllers)
    [ -f "${RUN:-}/config.json" ] || { echo "gpu.sh controllers: RUN=an MB run directory in the working tree" >&2; exit 2; }
    tag=${TAG:-controllers}; out=/tmp/mbrl-controllers-$tag
    ( trap exit TERM; while sleep 20 & wait $!; do cp -f "$out/controllers.csv" "$OUT/controllers-$tag.csv" 2>/dev/null; done ) &
    pid=$!
    timeout --foreground -s TERM "${LIMIT:-500}" python "$here/clone_study.py" "$RUN" --out "$out" --label-episode -1 \
      --expert-starts cold "$@" 2>&1 | quiet | tee -a "$OUT/controllers-${tag}_log.txt"
    code=${PIPESTATUS[0]}
    kill "$pid"; wait "$pid" 2>/dev/null; cp -f "$out/controllers.csv" "$OUT/controllers-$tag.csv" 2>/dev/null
    exit "$code" ;;
  mbpo)  # SIGTERM at $LIMIT stops it after a committed epoch; the same command continues it
    run=/tmp/mbrl-mbpo; what=(halfcheetah --preset mbpo --seeds ${SEEDS:-0 1 2 3 4})
    [ -f "$run/config.json" ] && what=(--resume)  # its saved config and seeds
    # --foreground: without it timeout signals python and then its whole process group, and a
    # second SIGTERM that lands apart from the first quits at once, losing the epoch under way
    timeout --foreground -s TERM "${LIMIT:-500}" python -m mbrl_jax mbpo "${what[@]}" --out "$run" "$@" 2>&1 | quiet | tee -a "$OUT/mbpo_log.txt"
    cp -f "$run/metrics.csv" "$OUT/mbpo_metrics.csv" 2>/dev/null
    [ -d "$run/checkpoints/95" ] && echo "mbpo: finished" || echo "mbpo: not finished; run the same command again" ;;
  env-options)
    for name in default options; do
      set_args=(); [ "$name" = options ] && set_args=(--set env.ls_iterations=4 env.solver_tolerance=1e-5)
      python -m mbrl_jax sweep --preset paper --seeds ${SEEDS:-3 4 5} --out "/tmp/mbrl-env-options-$name" "${set_args[@]}" \
        --time-limit "${LIMIT:-250}" 2>&1 | quiet | sed "s/^/[$name] /" | tee -a "$OUT/env_options_log.txt"
      cp -f "/tmp/mbrl-env-options-$name/results/summary.md" "$OUT/${name}_summary.md" 2>/dev/null
    done ;;
  solver)
    timeout 200 python "$here/trace_mjx.py" --batch 30 --steps 100 --trace --top 12 --variants \
      default ls=4,tol=1e-5 ${EXTRA_VARIANTS:-} 2>&1 | quiet | grep -v "^$" | tee "$OUT/trace.txt"
    set -- env.ls_iterations=4 env.solver_tolerance=1e-5
    echo "paper run with: $*" | tee -a "$OUT/trace.txt"
    sweep "${TAG:-solver}" --preset paper --seeds ${SEEDS:-0 1 2} --set planner.unroll=15 "$@" ;;
  bench)
    timeout 80 python "$here/profile_mpc.py" --only train 2>&1 | grep "^train" | tee "$OUT/train_profile.txt"
    timeout 300 python "$here/bench.py" --sizes gpu --skip-start --write 2>&1 | grep -E "^\||^###|^jax" | tee "$OUT/bench.txt"
    cp docs/BENCHMARKS.md "$OUT/"
    [ -n "${PAPER_S:-}" ] && LIMIT=$PAPER_S sweep paper --preset paper --seeds 0 1 2 --set planner.unroll=15 ;;
  profile)
    P="python $here/profile_mpc.py --steps 100"
    t() { timeout "$1" "${@:2}" 2>&1 | grep -E "^(env|plan|mpc) |Error|error:"; }
    t 100 $P --batches 1 --only env mpc --ls-iterations 50
    t 100 $P --batches 1 30 --ls-iterations 8 --unroll 15 --only env mpc
    t 60 $P --batches 30 --only mpc --ls-iterations 50
    XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL t 60 $P --batches 1 --ls-iterations 8 --only env
    t 120 $P --batches 1 1024 --steps 20 --unroll 15 --only mpc
    t 120 $P --batches 1 1024 --steps 20 --unroll 15 --only mpc --predict-dtype bfloat16 ;;
  scaling)
    export NCCL_NVLS_ENABLE=0
    n=$(nvidia-smi -L | wc -l); gpus=(1); for g in 2 4 8; do [ "$g" -le "$n" ] && gpus+=("$g"); done
    weak=(); [ "${WEAK:-0}" = 1 ] && weak=(--weak)
    python "$here/scaling.py" --gpus "${gpus[@]}" "${weak[@]}" --out /tmp/mbrl-scaling -- --preset paper \
      --studies horizon --seeds 0 1 2 3 4 5 6 7 --iterations "${ITERATIONS:-5}" 2>&1 | quiet | tee -a "$OUT/scaling_log.txt"
    cp -f /tmp/mbrl-scaling/scaling.md "$OUT/" 2>/dev/null ;;
  processes)
    export NCCL_NVLS_ENABLE=0
    n=$(nvidia-smi -L | wc -l)
    for p in 1 2 4 8; do
      [ "$p" -le "$n" ] || break
      start=$(date +%s)
      ONE_GPU_EACH=1 PYTHON=python bash "$here/local_sweep.sh" "$p" --preset paper --studies horizon --seeds 0 1 2 3 4 5 6 7 \
        --iterations "${ITERATIONS:-5}" --out "/tmp/mbrl-processes-$p" 2>&1 | quiet | tee -a "$OUT/processes_log.txt"
      echo "| $p processes x 1 GPU | $(( $(date +%s) - start )) s |" | tee -a "$OUT/processes.md"
    done ;;
  *) echo "gpu.sh: unknown task $task (see the list at the top of this file)" >&2; exit 2 ;;
esac
