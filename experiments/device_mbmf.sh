#!/usr/bin/env bash
# MB-MF against MF over 3 seeds at brax's PPO scale on the device (issue: the study at GPU scale, item
# 5): the paper preset's MB runs (one sweep program), then per run distillation with DAgger, brax PPO
# from the best distilled policy and PPO from scratch, $STEPS env steps each (default 20 M). Every part
# is resumable (the sweep from its checkpoints, finished MB-MF stages reused), so the same command in
# the next call continues. $OUT gets mbmf.tgz (summary.md, the figure, every stage's metrics.csv),
# refreshed while it runs, and mbmf_log.txt.
set -u
export PYTHONUNBUFFERED=1
mb=/tmp/mbrl-mb; out=/tmp/mbrl-mbmf; mkdir -p "$out"
pack() { tar czf "$OUT/mbmf.tgz" --ignore-failed-read -C /tmp mbrl-mbmf mbrl-mb/results 2>/dev/null; }
( while sleep 30; do pack; done ) &
{ python -m mbrl_jax sweep --preset paper --seeds ${SEEDS:-0 1 2} --out "$mb" --time-limit "${LIMIT:-480}" &&
  [ -f "$mb/finished" ] &&
  python experiments/mbmf_seeds.py "$mb/programs/baseline" --runs 0 1 2 --preset paper \
    --timesteps "${STEPS:-20000000}" --out "$out"; } 2>&1 | grep -vE "Warning|warn|settotalmass" | tee -a "$OUT/mbmf_log.txt"
kill %1; pack
