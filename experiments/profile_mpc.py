"""Where the time of one MPC control step goes: the MJX step, the planner, and both together.

    python experiments/profile_mpc.py --ls-iterations 50       # brax's solver settings, B = 1
    python experiments/profile_mpc.py --unroll 15 --batches 1 10 --predict-dtype bfloat16

Each component runs inside one jitted `lax.scan` over `--steps` control steps (as in an MPC
episode), timed as the median of repeated calls after a compiling call. Prints one line per
measurement: component, batch, ms per control step, compile seconds. Run it under different
XLA_FLAGS to compare runtime settings; docs/BENCHMARKS.md records what was found.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import jax
import jax.numpy as jnp
from bench import bench_train, model_params, timed

from mbrl_jax import configs, envs, models, planning, rollout, training


def env_only(env, b, steps):
  run = rollout.make_rollout(env, rollout.random_policy(6), steps)
  return jax.jit(lambda key: run(None, envs.reset_batch(env, key, b), (), key).transitions.reward)


def plan_only(plan_fn, params, cfg, b, steps):
  """`steps` sequential plans from fixed observations; the key chain keeps them sequential."""

  def fn(params, key):
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), planning.init_planner_state(cfg, 6))

    def step(c, _):
      key, state = c
      key, sub = jax.random.split(key)
      a, state, _ = jax.vmap(plan_fn, in_axes=(None, None, 0, 0))(
        params, jnp.zeros(17), jax.random.split(sub, b), state
      )
      return (key, state), a

    return jax.lax.scan(step, (key, state), None, length=steps)[1]

  return jax.jit(fn)


def mpc(env, plan_fn, cfg, b, steps):
  run = rollout.make_rollout(env, rollout.batched_planner_policy(plan_fn), steps)

  def fn(params, key):
    ps = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), planning.init_planner_state(cfg, 6))
    return run(params, envs.reset_batch(env, key, b), ps, key).transitions.reward

  return jax.jit(fn)


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--batches", type=int, nargs="+", default=[1])
  p.add_argument("--steps", type=int, default=100)
  p.add_argument("--candidates", type=int, default=1000)
  p.add_argument("--horizon", type=int, default=15)
  p.add_argument("--hidden", type=int, nargs="+", default=[500, 500])
  p.add_argument("--ls-iterations", type=int, default=8, help="MJX line-search cap (brax's model: 50)")
  p.add_argument("--solver-iterations", type=int, default=None)
  p.add_argument("--unroll", type=int, default=1, help="planner horizon-loop unroll")
  p.add_argument("--predict-dtype", default="float32", choices=configs.PREDICT_DTYPES)
  p.add_argument("--only", choices=("env", "plan", "mpc", "train"), nargs="+", default=["env", "plan", "mpc"])
  p.add_argument("--repeats", type=int, default=3)
  args = p.parse_args()
  env = envs.make_env(
    configs.EnvConfig(
      episode_length=args.steps, ls_iterations=args.ls_iterations, solver_iterations=args.solver_iterations
    )
  )
  cfg = configs.RandomShootingConfig(horizon=args.horizon, num_candidates=args.candidates, unroll=args.unroll)
  model, params = model_params(tuple(args.hidden), args.predict_dtype)
  plan_fn = planning.make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward)
  tag = (
    f"ls={env.mjx_model.opt.ls_iterations} it={env.mjx_model.opt.iterations} unroll={args.unroll} "
    f"K={args.candidates} H={args.horizon} {args.predict_dtype} flags={os.environ.get('XLA_FLAGS', '')!r}"
  )
  key = jax.random.PRNGKey(0)
  if "train" in args.only:  # minibatch sampling: searchsorted as a loop vs unrolled
    for method in ("scan", "scan_unrolled"):
      training._searchsorted_method = lambda: method
      for row in bench_train(100_000, tuple(args.hidden), 512, args.repeats):
        print(f"train searchsorted={method}: {row[1]} ({row[2]})", flush=True)
  for b in args.batches:
    jobs = {
      "env": lambda: (env_only(env, b, args.steps), (key,)),
      "plan": lambda: (plan_only(plan_fn, params, cfg, b, args.steps), (params, key)),
      "mpc": lambda: (mpc(env, plan_fn, cfg, b, args.steps), (params, key)),
    }
    for name in [n for n in args.only if n != "train"]:
      fn, fn_args = jobs[name]()
      first, med = timed(fn, *fn_args, repeats=args.repeats)
      print(f"{name:4s} B={b:<5d} {med / args.steps * 1e3:8.3f} ms/step  compile {first:5.1f}s  {tag}", flush=True)


if __name__ == "__main__":
  main()
