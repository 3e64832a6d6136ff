"""How an MPC episode's time splits between the planner and the MJX step (one-off diagnostic).

    python experiments/diag_mpc.py --preset paper
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402

from mbrl_jax import configs, mbrl  # noqa: E402


def time_collect(cfg, repeats=2):
  m = mbrl.make_mbrl(cfg)
  state, _ = jax.jit(m.init)(jax.random.PRNGKey(0))
  collect = jax.jit(m.collect)
  t0 = time.perf_counter()
  jax.block_until_ready(collect(state, jax.random.PRNGKey(1)))
  compile_s = time.perf_counter() - t0
  times = []
  for i in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(collect(state, jax.random.PRNGKey(2 + i)))
    times.append(time.perf_counter() - t0)
  return compile_s, min(times)


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--preset", default="paper")
  p.add_argument("--episode-length", type=int, default=200)
  args = p.parse_args()
  base = configs.replace(configs.get_preset(args.preset), **{"env.episode_length": args.episode_length,
                                                             "data.random_episodes": 1})
  T = args.episode_length
  print(f"device {jax.devices()[0]}, episode {T} steps, {base.data.mpc_episodes} envs")
  for k, h in [(base.planner.num_candidates, base.planner.horizon), (1, 1)]:
    for n in [base.data.mpc_episodes]:
      cfg = configs.replace(base, **{"planner.num_candidates": k, "planner.horizon": h, "data.mpc_episodes": n})
      c, t = time_collect(cfg)
      print(f"K={k:5d} H={h:3d} envs={n:3d}: {1e3 * t / T:8.3f} ms/control step (compile+first {c:.1f}s)", flush=True)


if __name__ == "__main__":
  main()
