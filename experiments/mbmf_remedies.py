"""What pulls a fine-tuned policy down at PPO's start, measured: one distilled policy, PPO from it
under each variant of the MB-MF config, every evaluation by the stages' one evaluator.

    python experiments/mbmf_remedies.py runs/mb3/programs/baseline --run-index 0 --out runs/remedies \
        --timesteps 153600 --num-evals 4 \
        --variant random-critic critic.rounds=0 --variant critic \
        --variant critic+kl ppo.learning_rate_schedule=adaptive_kl

Each `--variant NAME [FIELD=VALUE ...]` is a set of MB-MF config fields over the `cpu` preset (no
fields: the preset itself). Distillation runs once (the variants must agree on its fields). Writes
OUT/remedies.csv (one row per variant and evaluation, with the critic's fit) and OUT/remedies.md,
and prints the table. The label-noise probe (`--label-noise`) labels the expert's own states twice
with the run's planner and model and reports how far two labels of one state differ, next to the
spread of the actions.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _script import ScriptParser

from mbrl_jax import configs, dagger, envs, evaluator, mbmf, mbmf_dir, reporting
from mbrl_jax import distill as distill_lib
from mbrl_jax.checkpoint import Checkpointer


def label_noise(expert: mbmf.Expert, n: int, key) -> dict:
  """Two MPC labels of each of `n` of the expert's own states (other keys): their mean squared
  difference per action dimension, against the variance of the expert's actions."""
  obs, actions, _ = expert.latest_mpc_data(1)
  idx = np.linspace(0, obs.shape[0] - 1, n).astype(int)
  labels = jax.jit(expert.make_labeler())
  k1, k2 = jax.random.split(key)
  a, b = labels(obs[idx], k1), labels(obs[idx], k2)
  return {
    "states": n,
    "label_mse": float(jnp.mean(jnp.square(a - b))),
    "recorded_vs_label_mse": float(jnp.mean(jnp.square(a - actions[idx]))),
    "action_var": float(jnp.mean(jnp.var(actions, axis=0))),
  }


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("mb_dir", type=Path, help="a finished MB directory (config.json and checkpoints/)")
  p.add_argument("--run-index", type=int, default=0)
  p.add_argument("--seed", type=int, default=0, help="the MB-MF seed")
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--preset", default="cpu")
  p.add_argument("--timesteps", type=int, default=153_600)
  p.add_argument("--num-evals", type=int, default=4)
  p.add_argument("--variant", nargs="+", action="append", required=True, metavar="NAME [FIELD=VALUE ...]")
  p.add_argument("--label-noise", type=int, default=0, metavar="STATES", help="probe the labels of this many states")
  p.add_argument(
    "--distilled",
    type=Path,
    default=None,
    metavar="MBMF_DIR",
    help="start from this MB-MF directory's distilled policy",
  )
  args = p.parse_args()
  logging.basicConfig(level=logging.INFO, format="%(message)s")  # the stages' messages, as the CLI prints them
  base = configs.replace(
    configs.MBMF_PRESETS[args.preset],
    **{"seed": args.seed, "ppo.num_timesteps": args.timesteps, "ppo.num_evals": args.num_evals},
  )
  variants = {v[0]: configs.replace(base, **configs.parse_overrides(v[1:])) for v in args.variant}
  if len({c.distill for c in variants.values()}) != 1:
    p.error("--variant: the variants must share their distill fields (one distillation)")
  args.out.mkdir(parents=True, exist_ok=True)
  expert = mbmf.Expert(args.mb_dir, args.run_index)
  env = envs.make_env(expert.config.env)
  T = expert.config.env.episode_length
  first = next(iter(variants.values()))
  nets = distill_lib.make_networks(first.distill, envs.observation_size(env), env.action_size)
  evaluate = jax.jit(evaluator.make_evaluator(env, nets, T, first.eval_episodes))
  lines = [f"# MB-MF remedies\n\n- command: `{' '.join(['python'] + sys.argv)}`"]
  lines.append(f"- MPC expert: {expert.history[-1]['return_mean']:.1f} (iteration {expert.iteration})")
  if args.label_noise:
    noise = label_noise(expert, args.label_noise, jax.random.PRNGKey(args.seed))
    lines.append(f"- label noise: {noise}")
    print(lines[-1])
  if args.distilled is not None:  # its config's distill fields, its DAgger steps
    saved = configs.MBMFConfig.from_dict(json.loads((args.distilled / "config.json").read_text()))
    ckpt = Checkpointer(args.distilled / "distill")
    try:
      init, _ = ckpt.restore(ckpt.latest_step(), mbmf_dir.abstract_params(expert.config.env, saved))
    finally:
      ckpt.close()
    distill_rows = [r for r in reporting.read_metrics_csv(args.distilled / "metrics.csv") if r["stage"] == "distill"]
    dagger_steps = int(distill_rows[-1]["env_steps"]) - expert.env_steps
    variants = {name: dataclasses.replace(c, distill=saved.distill) for name, c in variants.items()}
  else:
    init, distill_rows, dagger_steps = dagger.distill(expert, first, evaluate=evaluate)
  lines.append(f"- distilled policy: {max(r['return_mean'] for r in distill_rows):.1f} ({len(distill_rows)} rounds)")
  rows = []
  for name, config in variants.items():
    offset = expert.env_steps + dagger_steps
    _, out = mbmf.ppo_stage(env, config, T, init, offset, "ppo", lambda r: None, evaluate)
    rows += [{"variant": name, **r} for r in out["rows"]]
    reporting.write_metrics_csv(args.out / "remedies.csv", rows)
  lines += ["", "| variant | critic explained variance | sampled return | evaluations (PPO steps: return) |"]
  lines.append("| --- | --- | --- | --- |")
  for name in variants:
    mine = [r for r in rows if r["variant"] == name]
    crit = [r for r in mine if r["stage"] == "critic"]
    evals = ", ".join(f"{r['ppo_steps']}: {r['return_mean']:.1f}" for r in mine if r["stage"] == "ppo")
    ev = f"{crit[0]['explained_variance']:.3f}" if crit else "-"
    sampled = f"{crit[0]['sampled_return_mean']:.1f}" if crit else "-"
    lines.append(f"| {name} | {ev} | {sampled} | {evals} |")
  (args.out / "remedies.md").write_text("\n".join(lines) + "\n")
  print("\n".join(lines))


if __name__ == "__main__":
  main()
