"""Does a warm-started MPC expert's last action tell its next one? Fits the MB-MF preset's policy
(distill.make_fit, its network and epochs) to the expert's recorded MPC actions from the state
alone, and from the state with the previous one or two actions appended, and prints each fit's
held-out action MSE (the last recorded episode is held out).

    python experiments/clone_inputs.py runs/pets-cpu-s0 --iterations 8

If the expert's action were a function of its recent actions as well as the state (CEM warm started
from the last plan carries it over), the longer inputs would fit the held-out episode better.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _script import ScriptParser

from mbrl_jax import configs, envs, mbmf
from mbrl_jax import distill as distill_lib


def episodes(expert: mbmf.Expert, iterations: int):
  """(obs [E, T, O], actions [E, T, A]) of the last `iterations` MPC episodes (full-length only)."""
  obs, act, _ = (np.asarray(x) for x in expert.latest_mpc_data(iterations))
  t = expert.config.env.episode_length
  e = obs.shape[0] // t
  return obs[: e * t].reshape(e, t, -1), act[: e * t].reshape(e, t, -1)


def shifted(actions: np.ndarray, lag: int) -> np.ndarray:
  """actions [E, T, A] moved `lag` steps later within each episode, zeros before its start."""
  return np.concatenate([np.zeros_like(actions[:, :lag]), actions[:, :-lag]], axis=1)


def held_out_mse(config: configs.DistillConfig, inputs: np.ndarray, actions: np.ndarray, key) -> float:
  """The fit's held-out action MSE: inputs [E, T, I] -> actions [E, T, A], the last episode held out."""
  e, t = inputs.shape[:2]
  networks = distill_lib.make_networks(config, inputs.shape[-1], actions.shape[-1])
  params = distill_lib.init_params(networks, inputs.shape[-1], key)
  is_val = jnp.asarray(np.arange(e * t) >= (e - 1) * t)
  fit = jax.jit(distill_lib.make_fit(config, networks))
  x, y = jnp.asarray(inputs.reshape(e * t, -1)), jnp.asarray(actions.reshape(e * t, -1))
  return float(fit(params, x, y, is_val, key)[1].val_mse)


def main(argv=None) -> int:
  p = ScriptParser(description=__doc__.split("\n\n")[0])
  p.add_argument("mb_dir", type=Path, help="a finished run directory (the expert)")
  p.add_argument("--iterations", type=int, default=8, help="the last N iterations' MPC episodes (default 8)")
  p.add_argument("--preset", default="cpu", choices=sorted(configs.MBMF_PRESETS), help="the MB-MF preset's distill")
  p.add_argument("--seed", type=int, default=0)
  args = p.parse_args(argv)
  if args.iterations < 2:
    p.error("--iterations: needs at least 2 (one episode is held out)")
  expert = mbmf.Expert(args.mb_dir)
  if envs.terminates(expert.env):
    p.error(f"{args.mb_dir}: its body's episodes end early; this probe splits full-length episodes only")
  obs, act = episodes(expert, args.iterations)
  config = configs.MBMF_PRESETS[args.preset].distill
  print(f"expert {args.mb_dir} (iteration {expert.iteration}): {obs.shape[0]} episodes of {obs.shape[1]} steps")
  print(f"action variance per dimension {act.var(axis=(0, 1)).mean():.3f}; ", end="")
  print(f"mean squared change from one step to the next {np.mean((act[:, 1:] - act[:, :-1]) ** 2):.3f}")
  key = jax.random.PRNGKey(args.seed)
  variants = {
    "state": obs,
    "state, a[t-1]": np.concatenate([obs, shifted(act, 1)], -1),
    "state, a[t-1], a[t-2]": np.concatenate([obs, shifted(act, 1), shifted(act, 2)], -1),
  }
  print("| policy input | held-out action MSE |\n| --- | --- |")
  for name, x in variants.items():
    print(f"| {name} | {held_out_mse(config, x, act, key):.3f} |", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
