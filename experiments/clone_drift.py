"""Whether a distilled policy leaves the states it was cloned on: its actions against fresh cold
plans of the run's planner on the expert's recorded states, and on the states of the policy's own
evaluator episodes.

    python experiments/clone_drift.py runs/pets-cpu-s0 runs/relabel30 --iterations 30

MB_DIR is the expert's MB run; MBMF_DIR holds the distilled policy (`mbmf --stages distill`),
whose labels were cold plans of `--iterations` rounds (`distill.relabel`; default: the run's
own). Three sets of states: every 8th of the expert's last MPC episode, the first 64 steps (half
of a shorter episode) of the policy's first evaluator episode, and every 15th step after them.
Each row: the mean squared difference per action dimension between the policy's mode action and
one cold plan's first action, the plans' variance over the set, the mean |action| of each, and the
mean squared distance from each state to the nearest state of the reference set. `--labels FILE`
makes a distillation's held-out states (its labels/roundK.npz) the reference set instead, and
`--candidates`/`--states` size a stronger, slower planner's probe; a second plan of each state with
another key measures the plans' own noise. Prints the evaluator's returns and a table.

    python experiments/clone_drift.py runs/pets-cpu-s0 runs/clone --iterations 30 --candidates 2000 \
        --labels runs/clone/labels/round4.npz --states 24
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from _script import ScriptParser

from mbrl_jax import configs, envs, evaluator, mbmf, mbmf_dir
from mbrl_jax import distill as distill_lib


def _spaced(x, n):
  """At most n rows of x, evenly spaced (all of them when n is None or x has fewer)."""
  return x if n is None or len(x) <= n else x[np.linspace(0, len(x) - 1, n).astype(int)]


def drift_rows(
  expert: mbmf.Expert, mbmf_path: Path, iterations, key, candidates=None, labels=None, states=None
) -> tuple:
  """(the evaluator's returns [E], {set name: row}) for the distilled policy of `mbmf_path`.

  The plans are cold, of `iterations` rounds of `candidates` sequences (None: the run's own). The
  reference set (what the distances are to) is the expert's last MPC episode, whose row takes
  every 8th of its states, or, with `labels` (a distillation's labels/roundK.npz), that file's
  held-out states. `states` caps each set (evenly
  spaced), for a planner too slow to label them all."""
  config, params = mbmf_dir.load_policy(mbmf_path, "distill")
  T = expert.config.env.episode_length
  # The distances are to the whole reference set; its own row takes every 8th of the expert's states.
  if labels is None:  # read before any compile, so that a bad file is refused at once
    reference = np.asarray(expert.latest_mpc_data(1)[0][:T])  # the last episode's states, in order
    name, first = "the expert's last episode, every 8th state", reference[::8]
  else:
    obs, _, is_val, _ = mbmf_dir.load_labels(labels, expert)
    reference = first = obs[is_val]
    name = f"{Path(labels).name}'s held-out states"
  env = expert.env
  nets = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  act = jax.jit(lambda p, o: distill_lib.mode_policy(nets)(p, o, None, ())[0])
  ev = jax.jit(evaluator.make_evaluator(env, nets, T, config.eval_episodes))(params, evaluator.eval_key(config))
  label = jax.jit(expert.make_labeler(iterations=iterations, candidates=candidates))
  early = min(64, T // 2)  # a short episode (the tests' bodies) keeps both of the policy's sets
  sets = {
    name: _spaced(first, states),
    f"the policy's episode 0, steps 0-{early - 1}": _spaced(np.asarray(ev.obs[:early, 0]), states),
    "the policy's episode 0, every 15th step after": _spaced(np.asarray(ev.obs[early::15, 0]), states),
  }
  # The first plans use `key` itself, so the rows documented before the second plan existed stand.
  second_key = jax.random.fold_in(key, 1)
  rows = {}
  for name, obs in sets.items():
    plans, acts = np.asarray(label(obs, key)), np.asarray(act(params, obs))
    again = np.asarray(label(obs, second_key))  # the plan's own noise: a second plan of each state
    nearest = np.sum(np.square(obs[:, None] - reference[None]), axis=-1).min(axis=1)
    rows[name] = {
      "states": obs.shape[0],
      "policy_vs_plan_mse": float(np.mean(np.square(acts - plans))),
      "two_plans_mse": float(np.mean(np.square(again - plans))),
      "plan_var": float(np.mean(np.var(plans, axis=0))),
      "plan_abs": float(np.mean(np.abs(plans))),
      "policy_abs": float(np.mean(np.abs(acts))),
      "nearest_sq_distance": float(np.mean(nearest)),
    }
  return np.asarray(ev.returns), rows


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("mb_dir", type=Path, help="the expert's finished MB directory")
  p.add_argument("mbmf_dir", type=Path, help="an MB-MF directory with a finished distill stage")
  p.add_argument("--iterations", type=int, default=None, help="the cold plans' CEM rounds (default: the run's own)")
  p.add_argument(
    "--candidates", type=int, default=None, help="the cold plans' sequences per round (default: the run's own)"
  )
  p.add_argument(
    "--labels", type=Path, default=None, help="a labels/roundK.npz whose held-out states are the reference set"
  )
  p.add_argument("--states", type=int, default=None, help="at most this many states per set, evenly spaced")
  p.add_argument("--run-index", type=int, default=0)
  args = p.parse_args()
  for flag in ("iterations", "candidates", "states"):
    if getattr(args, flag) is not None and getattr(args, flag) < 1:
      p.error(f"--{flag}: must be an integer >= 1 (got {getattr(args, flag)})")
  expert = mbmf.Expert(args.mb_dir, args.run_index)
  try:
    returns, rows = drift_rows(
      expert, args.mbmf_dir, args.iterations, jax.random.PRNGKey(11), args.candidates, args.labels, args.states
    )
  except configs.ConfigError as e:  # e.g. a --labels file of another body or expert, or not one at all
    p.error(f"--labels: {e.message}{e.got}" if e.field == "distill.labels_from" else str(e))
  print(f"the policy on the evaluator's episodes: {', '.join(f'{r:.1f}' for r in returns)} (mean {returns.mean():.1f})")
  print(
    "| states | n | policy vs plan MSE | two plans' MSE | plans' variance | mean abs plan | mean abs policy |"
    " sq. distance to the reference set |"
  )
  print("| --- | --- | --- | --- | --- | --- | --- | --- |")
  for name, r in rows.items():
    cells = (
      r["policy_vs_plan_mse"],
      r["two_plans_mse"],
      r["plan_var"],
      r["plan_abs"],
      r["policy_abs"],
      r["nearest_sq_distance"],
    )
    print(f"| {name} | {r['states']} | " + " | ".join(f"{c:.3f}" for c in cells) + " |")


if __name__ == "__main__":
  main()
