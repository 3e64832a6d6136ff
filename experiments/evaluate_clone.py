"""A finished MB-MF stage's policy scored by the one evaluator (`evaluator.make_evaluator` on the start
states that `evaluator.eval_key` draws), on this machine: a clone made elsewhere (a GPU's `gpu.sh clone`
directory) set beside an expert scored here.

    python experiments/evaluate_clone.py runs/clone-t8b runs/clone-t8s1b --episodes 64 --eval-seed 0

`--eval-seed S` draws the start states of seed S's evaluator (default: each directory's own seed),
so that clones of other seeds are scored on the episodes an expert row was scored on. Prints one
line per directory; `--csv FILE` writes them as rows.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import jax
from _script import ScriptParser

from mbrl_jax import configs, envs, evaluator, mbmf_dir
from mbrl_jax import distill as distill_lib


def score(path: Path, stage: str, episodes: int, eval_seed, compiled: dict | None = None) -> dict:
  """The evaluator's return columns for `stage`'s policy in MB-MF directory `path`. `compiled`
  keeps one jitted evaluator per env and policy network, so that directories alike compile once."""
  config, params = mbmf_dir.load_policy(path, stage)
  env_config = mbmf_dir.expert_env_config(path)
  compiled = {} if compiled is None else compiled
  like = (env_config, config.distill.hidden_sizes, config.distill.value_hidden_sizes)
  if like not in compiled:
    env = envs.make_env(env_config)
    networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
    compiled[like] = jax.jit(evaluator.make_evaluator(env, networks, env_config.episode_length, episodes))
  evaluate = compiled[like]
  seed = config.seed if eval_seed is None else eval_seed
  ev = evaluate(params, evaluator.eval_key(dataclasses.replace(config, seed=seed)))
  return {"dir": str(path), "stage": stage, "eval_seed": seed, **evaluator.evaluation_columns(ev)}


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("dirs", type=Path, nargs="+", help="MB-MF directories (`mbmf --out`)")
  p.add_argument("--stage", default="distill", choices=mbmf_dir.STAGES)
  p.add_argument("--episodes", type=int, default=64)
  p.add_argument("--eval-seed", type=int, default=None)
  p.add_argument("--csv", type=Path)
  args = p.parse_args()
  if args.episodes < 1:
    p.error("--episodes: must be an integer >= 1")
  rows, compiled = [], {}
  for path in args.dirs:
    try:
      r = score(path, args.stage, args.episodes, args.eval_seed, compiled)
    except configs.ConfigError as e:  # a directory without the stage: one line, the field's message
      p.error(e.message)
    rows.append(r)
    print(
      f"{path} ({args.stage}, evaluator seed {r['eval_seed']}, {args.episodes} episodes): return {r['return_mean']:.1f} "
      f"[{r['return_min']:.1f}, {r['return_max']:.1f}], quartiles {r['return_q25']:.1f} / {r['return_median']:.1f} / "
      f"{r['return_q75']:.1f}, std {r['return_std']:.1f}",
      flush=True,
    )
  if args.csv is not None:
    with open(args.csv, "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=list(rows[0]))
      w.writeheader()
      w.writerows(rows)


if __name__ == "__main__":
  main()
