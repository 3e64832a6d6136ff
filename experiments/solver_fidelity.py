"""How far MJX solver settings move HalfCheetah's dynamics from brax's own (iterations 4, line search 50).

    python experiments/solver_fidelity.py                       # the variants in VARIANTS
    python experiments/solver_fidelity.py --episodes 2 --steps 40 --snapshots 2 --variants ls=8,it=2

From states visited by random-action episodes of the reference simulator, every variant and the
reference step the same random actions for `--horizon` control steps. Reported per variant: the
observation gap after 1, 5 and `--horizon` steps, as RMS over dimensions in units of each
dimension's std of one-step changes (the units of the dynamics model's normalized delta targets,
so directly comparable with the learned model's open-loop error in metrics.csv), and the mean
absolute per-step reward gap. A learned model's one-step error is ~0.03-0.05 in these units.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import jax
import jax.numpy as jnp

from mbrl_jax import configs, envs

REFERENCE = configs.EnvConfig(ls_iterations=None, solver_iterations=None)
VARIANTS = ["ls=8 (default)", "ls=8,it=2", "ls=8,it=1", "ls=4,it=1", "ls=8,tol=1e-5", "ls=4"]


def make_variant(spec: str) -> configs.EnvConfig:
  """'ls=N,it=N,tol=X' (any subset, any order; words in parentheses ignored) -> EnvConfig.

  Unnamed settings keep the project's defaults; 'reference' is brax's own (line search 50).
  """
  if spec == "reference":
    return REFERENCE
  fields = {}
  for part in spec.split("(")[0].replace(" ", "").split(","):
    if part in ("default", ""):
      continue
    name, _, value = part.partition("=")
    if name not in ("ls", "it", "tol") or not value:
      raise SystemExit(f"unknown variant part {part!r} in {spec!r}")
    field = {"ls": "ls_iterations", "it": "solver_iterations", "tol": "solver_tolerance"}[name]
    fields[field] = float(value) if name == "tol" else int(value)
  return configs.EnvConfig(**fields)


def snapshots(env, key, episodes, steps, every):
  """Reference states at every `every`-th step of random episodes: pytree with [S] leading axis."""

  def step(state, k):
    action = jax.random.uniform(k, (episodes, 6), minval=-1.0, maxval=1.0)
    nxt = envs.step_batch(env, state, action)
    return nxt, (state, nxt.obs - state.obs)

  k0, k1 = jax.random.split(key)
  _, (states, deltas) = jax.lax.scan(step, envs.reset_batch(env, k0, episodes), jax.random.split(k1, steps))
  states = jax.tree.map(lambda x: x[every::every], states)
  states = jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), states)
  return states, jnp.std(deltas.reshape(-1, deltas.shape[-1]), axis=0)


def open_loop(env, states, actions):
  """states [S], actions [H, S, 6] -> (obs [H, S, O], reward [H, S])."""

  def step(state, a):
    nxt = envs.step_batch(env, state, a)
    return nxt, (nxt.obs, nxt.reward)

  return jax.lax.scan(step, states, actions)[1]


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--episodes", type=int, default=16)
  p.add_argument("--steps", type=int, default=1000)
  p.add_argument("--snapshots", type=int, default=10, help="start states per episode")
  p.add_argument("--horizon", type=int, default=15)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument(
    "--variants",
    nargs="+",
    default=VARIANTS,
    metavar="SPEC",
    help=f"e.g. 'ls=8,it=2' or 'ls=8,tol=1e-5' (default: {VARIANTS})",
  )
  args = p.parse_args()
  ref = envs.make_env(REFERENCE)
  key_data, key_act = jax.random.split(jax.random.PRNGKey(args.seed))
  every = max(1, args.steps // (args.snapshots + 1))
  states, delta_std = jax.jit(snapshots, static_argnums=(0, 2, 3, 4))(ref, key_data, args.episodes, args.steps, every)
  scale = jnp.maximum(delta_std, 1e-6)
  n = jax.tree.leaves(states)[0].shape[0]
  actions = jax.random.uniform(key_act, (args.horizon, n, 6), minval=-1.0, maxval=1.0)
  roll = jax.jit(open_loop, static_argnums=0)
  ref_obs, ref_rew = roll(ref, states, actions)
  marks = sorted({1, min(5, args.horizon), args.horizon})
  print(
    f"{n} start states from {args.episodes} random episodes of {args.steps} steps; gap = RMS over "
    f"dims of |obs - reference| / std(one-step change); reference: brax's iterations 4, line search 50"
  )
  print("| variant | " + " | ".join(f"obs gap @{h}" for h in marks) + " | reward gap per step |")
  print("| --- |" + " --- |" * (len(marks) + 1))
  for name in args.variants:
    cfg = make_variant(name)
    env = ref if cfg == REFERENCE else envs.make_env(cfg)  # the same env: no recompile
    obs, rew = roll(env, states, actions)
    gap = jnp.sqrt(jnp.mean(jnp.square((obs - ref_obs) / scale), axis=-1))  # [H, S]
    cells = [f"{float(jnp.mean(gap[h - 1])):.4f}" for h in marks]
    print(f"| {name} | " + " | ".join(cells) + f" | {float(jnp.mean(jnp.abs(rew - ref_rew))):.4f} |", flush=True)


if __name__ == "__main__":
  main()
