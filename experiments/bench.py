"""Benchmarks of the planner, the MPC loop, model training, MJX stepping and start-up time.

    python experiments/bench.py                 # sizes for this 2-core CPU
    python experiments/bench.py --sizes gpu     # the issue's full grid (B up to 1024), for a GPU
    python experiments/bench.py --tiny          # seconds; what the test suite runs

Every timing is the median of repeated calls after a warm-up call, with `block_until_ready` before
the clock is read; compilation is timed separately. Prints a table and, with --write, appends the
rows to docs/BENCHMARKS.md with the card, date, versions and this command.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from mbrl_jax import configs, data, envs, models, planning, rollout, training
from mbrl_jax.models import make_model

ROOT = Path(__file__).resolve().parents[1]


def timed(fn, *args, repeats: int = 5):
  """(compile+first call seconds, median seconds of `repeats` later calls)."""
  t0 = time.perf_counter()
  jax.block_until_ready(fn(*args))
  first = time.perf_counter() - t0
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - t0)
  return first, statistics.median(times)


def mlp_macs(hidden, obs_dim=17, act_dim=6) -> int:
  widths = [obs_dim + act_dim, *hidden, obs_dim]
  return sum(a * b for a, b in zip(widths[:-1], widths[1:]))


def model_params(hidden, predict_dtype="float32"):
  model = make_model(configs.DynamicsConfig(hidden_sizes=hidden, predict_dtype=predict_dtype), 17, 6)
  return model, model.init(jax.random.PRNGKey(0))


def bench_plan(grid, hidden, repeats):
  model, params = model_params(hidden)
  rows = []
  for k, h in grid:
    cfg = configs.RandomShootingConfig(horizon=h, num_candidates=k)
    fn = jax.jit(planning.make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward))
    state = planning.init_planner_state(cfg, 6)
    first, med = timed(fn, params, jnp.zeros(17), jax.random.PRNGKey(1), state, repeats=repeats)
    rows.append((f"plan() K={k} H={h} {hidden}", f"{med * 1e3:.2f} ms/action", f"compile {first:.1f}s"))
  return rows


def bench_mpc(batches, k, h, hidden, steps, repeats):
  model, params = model_params(hidden)
  env = envs.make_env(configs.EnvConfig(episode_length=steps))
  cfg = configs.RandomShootingConfig(horizon=h, num_candidates=k)
  plan_fn = planning.make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward)
  run = rollout.make_rollout(env, rollout.batched_planner_policy(plan_fn), steps)
  flop_per_step = 2 * k * h * mlp_macs(hidden)
  rows = []
  for b in batches:

    @jax.jit
    def episode(params, key):
      reset_key, key = jax.random.split(key)
      ps = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), planning.init_planner_state(cfg, 6))
      return run(params, envs.reset_batch(env, reset_key, b), ps, key).transitions.reward

    first, med = timed(episode, params, jax.random.PRNGKey(0), repeats=repeats)
    per_step = med / steps
    rows.append(
      (
        f"MPC episode B={b} K={k} H={h} {hidden}",
        f"{per_step * 1e3:.3f} ms/control step",
        f"{b / per_step:.0f} env-steps/s, {b * flop_per_step / per_step / 1e12:.2f} TFLOP/s eff., compile {first:.1f}s",
      )
    )
  return rows


def bench_env(batches, steps, repeats):
  env = envs.make_env(configs.EnvConfig(episode_length=steps))
  run = rollout.make_rollout(env, rollout.random_policy(6), steps)
  rows = []
  for b in batches:
    fn = jax.jit(lambda key: run(None, envs.reset_batch(env, key, b), (), key).transitions.reward)
    first, med = timed(fn, jax.random.PRNGKey(0), repeats=repeats)
    rows.append((f"MJX random steps B={b}", f"{b * steps / med:.0f} env-steps/s", f"compile {first:.1f}s"))
  return rows


def bench_train(n, hidden, batch, repeats):
  model = make_model(configs.DynamicsConfig(hidden_sizes=hidden, epochs=1, batch_size=batch), 17, 6)
  trainer = training.make_trainer(model)
  key = jax.random.PRNGKey(0)
  t = data.Transitions(
    obs=jax.random.normal(key, (n, 17)),
    action=jax.random.uniform(key, (n, 6)),
    next_obs=jax.random.normal(key, (n, 17)),
    reward=jnp.zeros(n),
  )
  view = data.training_view(data.add(data.empty(n, 17, 6), t, key, 0.0), data.empty(1, 17, 6), None)
  fn = jax.jit(trainer.train)
  first, med = timed(fn, trainer.init(key), view, key, repeats=repeats)
  return [
    (
      f"model training, 1 epoch, {n} samples, batch {batch}, {hidden}",
      f"{n / med:.0f} samples/s",
      f"compile {first:.1f}s",
    )
  ]


def bench_precision(hidden, k, h, n_states, episodes, steps, epochs, repeats):
  """bfloat16 vs float32 planning with a model fitted to random MJX data: speed, and the quality of
  the chosen actions, scored by the float32 model on the same K candidates."""
  env = envs.make_env(configs.EnvConfig(episode_length=steps))
  run = rollout.make_rollout(env, rollout.random_policy(6), steps)
  key = jax.random.PRNGKey(0)
  t = jax.jit(lambda key: run(None, envs.reset_batch(env, key, episodes), (), key).transitions)(key)
  flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), t)
  n = flat.obs.shape[0]
  cfg32 = configs.DynamicsConfig(hidden_sizes=hidden, epochs=epochs, batch_size=256)
  model32 = make_model(cfg32, 17, 6)
  model16 = make_model(dataclasses.replace(cfg32, predict_dtype="bfloat16"), 17, 6)
  trainer = training.make_trainer(model32)
  view = data.training_view(data.add(data.empty(n, 17, 6), flat, key, 0.1), data.empty(1, 17, 6), None)
  params = jax.jit(trainer.train)(trainer.init(key), view, key)[0].params
  cfg = configs.RandomShootingConfig(horizon=h, num_candidates=k)
  obs = flat.obs[jax.random.choice(key, n, (n_states,), replace=False)]
  keys = jax.random.split(jax.random.PRNGKey(1), n_states)

  def returns(model):  # [S, K] predicted returns of the same candidates
    def one(o, key):
      acts = planning.sample_candidates(cfg, key, 6)
      return planning.evaluate_sequences(models.mean_dynamics_fn(model), envs.halfcheetah_reward, params, o, acts)

    return jax.jit(jax.vmap(one))

  r32, r16 = returns(model32)(obs, keys), returns(model16)(obs, keys)
  best32, best16 = jnp.argmax(r32, -1), jnp.argmax(r16, -1)
  score = lambda idx: jnp.take_along_axis(r32, idx[:, None], -1)[:, 0]  # float32 model's verdict
  regret = (score(best32) - score(best16)) / jnp.maximum(score(best32) - r32.mean(-1), 1e-6)
  rows = []
  for name, model in (("float32", model32), ("bfloat16", model16)):
    fn = jax.jit(planning.make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward))
    first, med = timed(fn, params, obs[0], keys[0], planning.init_planner_state(cfg, 6), repeats=repeats)
    rows.append(
      (f"plan() K={k} H={h} {hidden}, {name} predictions", f"{med * 1e3:.2f} ms/action", f"compile {first:.1f}s")
    )
  rows.append(
    (
      f"bfloat16 vs float32 plans, {n_states} states of random MJX data, model fitted {epochs} epochs",
      f"{float(jnp.mean(best16 == best32)) * 100:.0f}% same sequence chosen",
      f"regret of the bf16 choice (float32 model's return, 0 = same as float32, 1 = a random "
      f"candidate): mean {float(jnp.mean(regret)):.4f}, max {float(jnp.max(regret)):.4f}",
    )
  )
  return rows


FIRST_ACTION = textwrap.dedent("""
    import time, sys
    t0 = float(sys.argv[1])
    import jax, jax.numpy as jnp
    if sys.argv[2]:
      jax.config.update("jax_compilation_cache_dir", sys.argv[2])
      jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from mbrl_jax import configs, envs, planning
    from mbrl_jax.models import make_model
    env = envs.make_env(configs.EnvConfig())
    model = make_model(configs.replace(configs.CPU, **{"dynamics.predict_dtype": "float32"}).dynamics,
                          envs.observation_size(env), env.action_size)
    params = model.init(jax.random.PRNGKey(0))
    cfg = configs.CPU.planner
    plan = jax.jit(planning.make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    a, _, _ = plan(params, state.obs, jax.random.PRNGKey(1), planning.init_planner_state(cfg, env.action_size))
    jax.jit(env.step)(state, a).obs.block_until_ready()
    print(time.time() - t0)
""")


def bench_start(cache_dir: Path):
  """Process start -> first planned action applied in MJX, without and with a warm persistent cache."""
  rows = []
  env = dict(os.environ, PYTHONPATH=str(ROOT))
  for label, cache in (("cold start (no compilation cache)", ""), ("warm start (persistent cache)", str(cache_dir))):
    if cache:  # fill the cache once
      subprocess.run(
        [sys.executable, "-c", FIRST_ACTION, str(time.time()), cache], env=env, check=True, capture_output=True
      )
    out = subprocess.run(
      [sys.executable, "-c", FIRST_ACTION, str(time.time()), cache], env=env, check=True, capture_output=True, text=True
    )
    rows.append((label + ", CPU preset planner", f"{float(out.stdout.split()[-1]):.1f} s to first action", ""))
  return rows


def bench_cem(cases, repeats):
  """One CEM action of a probabilistic ensemble with TS-inf particles, float32 and bfloat16.

  cases: [(label, K, P, H, iterations, E, elites, hidden)].
  """
  rows = []
  obs = jax.random.normal(jax.random.PRNGKey(0), (17,))
  for label, k, p, h, iters, e, elites, hidden in cases:
    for dtype in ("float32", "bfloat16"):
      cfg = configs.DynamicsConfig(
        kind="pe",
        hidden_sizes=hidden,
        activation="silu",
        ensemble_size=e,
        num_elites=elites,
        propagation="ts_inf",
        predict_dtype=dtype,
      )
      model = models.make_model(cfg, 17, 6)
      params = model.init(jax.random.PRNGKey(1))
      pc = configs.CEMConfig(horizon=h, num_candidates=k, num_particles=p, iterations=iters)
      fn = jax.jit(planning.make_planner(pc, models.make_dynamics_fn(model), envs.halfcheetah_reward))
      first, med = timed(fn, params, obs, jax.random.PRNGKey(2), planning.init_planner_state(pc, 6), repeats=repeats)
      widths = [17 + 6, *hidden, 2 * 17]  # a particle-step is one member's pass: mean and log-variance heads
      per_eval = sum(a * b for a, b in zip(widths[:-1], widths[1:]))
      macs = k * p * h * iters * per_eval
      rows.append(
        (
          f"CEM action ({label}): K={k} x P={p} x H={h} x {iters} iterations, {e}x({'x'.join(map(str, hidden))}) "
          f"PE ({per_eval / 1e3:.1f} k multiply-adds per evaluation), {elites} elites, TS-inf, {dtype}",
          f"{med * 1e3:.1f} ms",
          f"{2 * macs / med / 1e9:.0f} GFLOP/s; compile {first:.1f} s",
        )
      )
  return rows


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--sizes", choices=("cpu", "gpu"), default="gpu" if jax.default_backend() == "gpu" else "cpu")
  p.add_argument("--tiny", action="store_true", help="minimal sizes (a smoke test of this script)")
  p.add_argument("--write", action="store_true", help="append the table to docs/BENCHMARKS.md")
  p.add_argument("--skip-start", action="store_true", help="skip the cold/warm start measurement")
  p.add_argument(
    "--only",
    choices=("all", "cem"),
    default="all",
    help="cem: only the PETS-class CEM rows (mbrl-lib comparison and the pets preset's size)",
  )
  args = p.parse_args()
  paper_mlp = (500, 500)
  if args.tiny:
    plan_grid, mpc_b, env_b, steps, reps, train_n, hid = [(16, 3)], [1], [2], 8, 2, 512, (16, 16)
  elif args.sizes == "gpu":
    plan_grid, mpc_b, env_b, steps, reps, train_n, hid = (
      [(100, 5), (1000, 15), (4096, 30)],
      [1, 64, 1024],
      [1, 64, 1024],
      200,
      5,
      100_000,
      paper_mlp,
    )
  else:
    plan_grid, mpc_b, env_b, steps, reps, train_n, hid = (
      [(100, 5), (1000, 15), (4096, 30)],
      [1, 4],
      [1, 16],
      50,
      5,
      20_000,
      paper_mlp,
    )
  pets_hidden = (200, 200, 200, 200)
  cem_cases = (
    [("tiny", 16, 2, 3, 2, 2, 2, (16, 16))]
    if args.tiny
    else [
      # mbrl-lib's own figure was measured with its 2x500 network (24 -> 500 -> 500 -> 36: 280 k
      # multiply-adds per evaluation; ours is 23 -> 500 -> 500 -> 34, 278.5 k): the equal-work row.
      ("mbrl-lib's measured case, its 2x500 network", 1000, 20, 15, 5, 5, 5, paper_mlp),
      ("mbrl-lib's case with 4x200 members", 1000, 20, 15, 5, 5, 5, pets_hidden),
      ("the pets preset", 400, 20, 30, 5, 7, 5, pets_hidden),
    ]
  )
  rows = []
  if args.only == "cem":
    rows += bench_cem(cem_cases, reps)
    return _write(rows, args)
  rows += bench_plan(plan_grid, hid, reps)
  rows += bench_mpc(mpc_b, 16 if args.tiny else 1000, 3 if args.tiny else 15, hid, steps, reps if args.tiny else 2)
  rows += bench_env(env_b, steps, reps if args.tiny else 2)
  rows += bench_train(train_n, hid, 64 if args.tiny else 512, 2)
  if args.tiny:
    rows += bench_precision(hid, 16, 3, 4, 2, 8, 1, reps)
  else:
    rows += bench_precision(paper_mlp, 1000, 15, 64, 8, 200, 20, reps)
  rows += bench_cem(cem_cases, reps if args.tiny else 3)
  if not (args.tiny or args.skip_start):
    rows += bench_start(ROOT / ".jax_cache" / "bench")
  _write(rows, args)


def _write(rows, args):
  dev = jax.devices()[0]
  card = f"{dev.platform} {getattr(dev, 'device_kind', '')}".strip()
  if dev.platform == "cpu":
    card += f", {os.cpu_count()} cores"
  header = (
    f"### {card} — {datetime.date.today().isoformat()}\n\n"
    f"jax {jax.__version__}, python {platform.python_version()}; command: "
    f"`python experiments/bench.py {' '.join(sys.argv[1:])}`\n\n"
    "| what | result | notes |\n| --- | --- | --- |\n"
  )
  table = header + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows) + "\n"
  print(table)
  if args.write:
    path = ROOT / "docs" / "BENCHMARKS.md"
    if not path.exists():
      path.write_text("# Benchmarks\n\nProduced by `make bench` (experiments/bench.py); newest last.\n\n")
    with open(path, "a") as f:
      f.write("\n" + table)


if __name__ == "__main__":
  main()
