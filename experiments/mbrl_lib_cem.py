"""mbrl-lib's CEM action at the sizes of `bench.py --only cem`, for a side-by-side comparison.

Runs in a separate environment with mbrl-lib (PyTorch), not in the project's venv:

  python3.12 -m venv /tmp/mbrllib
  /tmp/mbrllib/bin/pip install mbrl==0.2.0 torch hydra-core==1.3.2 omegaconf==2.3.0
  /tmp/mbrllib/bin/python experiments/mbrl_lib_cem.py

(mbrl 0.2.0 pins hydra-core 1.0.3, which does not import on Python 3.12; 1.3.2 works for this.)
Each row is one `TrajectoryOptimizerAgent.act` of mbrl-lib's PETS setup: a GaussianMLP ensemble
(SiLU, TS-inf: `propagation_method="fixed_model"`), `ModelEnv` with HalfCheetah's reward, CEM over
K sequences of H steps with P particles each, the same network and sizes as bench.py's rows
(17 observation and 6 action dimensions: 23 inputs, 2 x 17 outputs). Prints a markdown table.
"""

import argparse
import platform
import time

import gymnasium
import hydra  # noqa: F401  (mbrl's planning instantiates through hydra)
import mbrl.models as models
import mbrl.planning as planning
import numpy as np
import omegaconf
import torch
from mbrl.env import termination_fns

OBS, ACT = 17, 6


class _Spaces:
  """What ModelEnv reads of a gym env: its spaces."""

  observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
  action_space = gymnasium.spaces.Box(-1.0, 1.0, (ACT,), np.float32)


def _reward(act, next_obs):  # HalfCheetah's: forward velocity minus control cost (next_obs[:, 8] here)
  return (next_obs[:, 8] - 0.1 * (act**2).sum(dim=1)).view(-1, 1)


def agent_for(k, p, h, iters, e, num_layers, hid, seed=0):
  net = models.GaussianMLP(
    in_size=OBS + ACT,
    out_size=OBS,
    device="cpu",
    num_layers=num_layers,
    ensemble_size=e,
    hid_size=hid,
    deterministic=False,
    propagation_method="fixed_model",
    activation_fn_cfg={"_target_": "torch.nn.SiLU"},
  )
  dynamics = models.OneDTransitionRewardModel(net, target_is_delta=True, normalize=True, learned_rewards=False)
  # The normalizer keeps its initial statistics (mean 0, std 1): the same arithmetic as fitted ones.
  generator = torch.Generator(device="cpu").manual_seed(seed)
  env = models.ModelEnv(_Spaces(), dynamics, termination_fns.no_termination, _reward, generator=generator)
  cfg = omegaconf.OmegaConf.create(
    {
      "_target_": "mbrl.planning.TrajectoryOptimizerAgent",
      "_recursive_": False,  # hydra >= 1.1 would build optimizer_cfg before its bounds are set
      "planning_horizon": h,
      "replan_freq": 1,
      "verbose": False,
      "action_lb": "???",
      "action_ub": "???",
      "optimizer_cfg": {
        "_target_": "mbrl.planning.CEMOptimizer",
        "num_iterations": iters,
        "elite_ratio": 0.1,
        "population_size": k,
        "alpha": 0.1,
        "device": "cpu",
        "lower_bound": "???",
        "upper_bound": "???",
        "return_mean_elites": True,
        "clipped_normal": False,
      },
    }
  )
  return planning.create_trajectory_optim_agent_for_model(env, cfg, num_particles=p)


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--repeats", type=int, default=3, help="timed actions per case (after one warm-up)")
  p.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's own choice)")
  args = p.parse_args()
  if args.threads:
    torch.set_num_threads(args.threads)
  cases = [  # (label, K, P, H, iterations, E, hidden layers, width): bench.py's rows
    ("its 2x500 network", 1000, 20, 15, 5, 5, 2, 500),
    ("4x200 members", 1000, 20, 15, 5, 5, 4, 200),
  ]
  print(
    f"mbrl-lib {__import__('mbrl').__version__}, torch {torch.__version__} ({torch.get_num_threads()} threads), "
    f"python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n"
  )
  print("| what | result | notes |\n| --- | --- | --- |")
  obs = np.random.default_rng(1).normal(size=OBS).astype(np.float32)
  for label, k, part, h, iters, e, layers, hid in cases:
    agent = agent_for(k, part, h, iters, e, layers, hid)
    with torch.no_grad():
      start = time.perf_counter()
      agent.act(obs)
      first = time.perf_counter() - start
      times = []
      for _ in range(args.repeats):
        start = time.perf_counter()
        agent.act(obs)
        times.append(time.perf_counter() - start)
    widths = [OBS + ACT] + [hid] * layers + [2 * OBS]
    per_eval = sum(a * b for a, b in zip(widths[:-1], widths[1:]))
    print(
      f"| mbrl-lib CEM action ({label}): K={k} x P={part} x H={h} x {iters} iterations, {e}x"
      f"({'x'.join([str(hid)] * layers)}) PE ({per_eval / 1e3:.1f} k multiply-adds per evaluation), TS-inf, "
      f"float32 | {np.median(times) * 1e3:.1f} ms | first action {first:.1f} s; {args.repeats} timed |",
      flush=True,
    )


if __name__ == "__main__":
  main()
