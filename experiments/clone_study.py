"""Where a distilled policy loses its MPC expert's return, measured on one expert: the noise of the
planner's labels (warm started along the expert's own episode, or planned from the initial state)
and the fit (behaviour cloning only, under each variant of the distill config).

    python experiments/clone_study.py runs/pets-cpu-50k-s0 --out runs/clone-study \
        --variant base --variant wide distill.hidden_sizes=512,512,512 distill.epochs=400

Each `--variant NAME [FIELD=VALUE ...]` sets MB-MF config fields over the `cpu` preset; every
variant clones the expert without DAgger (`distill.dagger_rounds=0`), scored by the stages' one
evaluator. The label probe (`--label-episode`, default the last) labels the states of one of the
expert's recorded MPC episodes twice each way with the run's planner and final model.
`--expert-starts cold --expert-iterations 30 --expert-candidates 150 600` scores the planner that
labels DAgger's states as a controller, each combination on the evaluator's episodes
(OUT/controllers.csv). Writes OUT/clone_study.csv and OUT/clone_study.md and prints the table.
"""

from __future__ import annotations

import copy
import logging
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _script import ScriptParser
from upside_down import upside_down

from mbrl_jax import configs, dagger, envs, evaluator, mbmf, reporting
from mbrl_jax import distill as distill_lib


def trajectory_labels(expert: mbmf.Expert, obs, key, warm: bool):
  """Planner labels of consecutive states obs [T, O] ([T, A]): with `warm`, each plan starts from
  the state the previous step's plan left, as in the expert's own MPC episode."""
  plan_fn, init = expert.model_planner(), expert.initial_planner_state()
  params = expert.state.model.params

  def step(state, x):
    o, k = x
    action, next_state, _ = plan_fn(params, o, k, state)
    return (next_state if warm else state), action

  return jax.lax.scan(step, init, (obs, jax.random.split(key, obs.shape[0])))[1]


def label_probe(expert: mbmf.Expert, episode: int, key) -> dict:
  """Two labellings each way of one recorded MPC episode's states: the mean squared difference of
  two labels of a state, and of a label to the action the expert took there, per action dimension,
  against the variance of the expert's actions."""
  c = expert.config
  if c.data.mpc_episodes != 1 or c.env.name in ("hopper", "walker2d", "ant", "humanoid"):
    raise SystemExit("--label-episode: needs one MPC episode per iteration of a body that never terminates")
  if not 1 <= episode <= expert.iteration:
    raise SystemExit(f"--label-episode: must be an MPC iteration, 1 to {expert.iteration} (got {episode})")
  T = c.env.episode_length
  obs, actions, _ = expert.latest_mpc_data(expert.iteration - episode + 1)
  obs, actions = obs[:T], actions[:T]  # the episode's states, in order (D_RL is time-major)
  label = jax.jit(lambda o, k, warm: trajectory_labels(expert, o, k, warm), static_argnums=2)
  out = {"states": T, "action_var": float(jnp.mean(jnp.var(actions, axis=0)))}
  for warm in (True, False):
    k1, k2 = jax.random.split(jax.random.fold_in(key, warm))
    a, b = label(obs, k1, warm), label(obs, k2, warm)
    name = "warm" if warm else "cold"
    out[f"{name}_label_vs_label_mse"] = float(jnp.mean(jnp.square(a - b)))
    out[f"{name}_label_vs_recorded_mse"] = float(jnp.mean(jnp.square(a - actions)))
  return out


def expert_by_start(expert: mbmf.Expert, config, start: str, iterations=None, candidates=None) -> dict:
  """The MPC expert on the evaluator's episodes with every plan started as `start` (a DAgger
  rollout that executes every label, `beta` = 1), with `iterations` refinement rounds per plan and
  `candidates` sequences per round (None: the run's own): how good the expert that labels DAgger's
  states is."""
  env = envs.make_env(expert.config.env)
  obs_dim = envs.observation_size(env)
  nets = distill_lib.make_networks(config.distill, obs_dim, env.action_size)
  params = distill_lib.init_params(nets, obs_dim, jax.random.PRNGKey(0))  # never acts: beta = 1
  rollout = expert.make_dagger_rollout(
    nets, config.eval_episodes, start=start, beta=1.0, iterations=iterations, candidates=candidates
  )
  ev, _ = jax.jit(rollout)(params, evaluator.eval_key(config))
  row = evaluator.evaluation_columns(ev)
  if expert.config.env.name == "halfcheetah":  # obs[1] is the torso's pitch
    row["upside_down_share"] = float(np.mean(upside_down(np.asarray(ev.obs)[..., 1])[np.asarray(ev.alive)]))
  return row


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("mb_dir", type=Path, help="a finished MB directory (config.json and checkpoints/)")
  p.add_argument("--run-index", type=int, default=0)
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--preset", default="cpu")
  p.add_argument("--label-episode", type=int, default=None, metavar="ITERATION", help="default: the last; -1 skips")
  p.add_argument("--variant", nargs="+", action="append", default=[], metavar="NAME [FIELD=VALUE ...]")
  p.add_argument(
    "--expert-starts",
    nargs="*",
    default=[],
    choices=configs.LABEL_STARTS,
    help="score the expert with its plans started so",
  )
  p.add_argument(
    "--expert-iterations",
    type=int,
    nargs="+",
    default=[None],
    metavar="N",
    help="with --expert-starts: the planner's refinement rounds per plan (default: the run's own)",
  )
  p.add_argument(
    "--expert-candidates",
    type=int,
    nargs="+",
    default=[None],
    metavar="K",
    help="with --expert-starts: the planner's candidate sequences per round (default: the run's own)",
  )
  p.add_argument("--eval-episodes", type=int, default=None, help="the evaluator's episodes (default: the preset's)")
  p.add_argument(
    "--controller-steps",
    type=int,
    default=None,
    metavar="T",
    help="with --expert-starts: the first T steps of each episode alone (default: the whole episode)",
  )
  args = p.parse_args()
  if any(n is not None and n < 1 for n in args.expert_iterations):
    p.error(f"--expert-iterations: must be integers >= 1 (got {args.expert_iterations})")
  if any(k is not None and k < 1 for k in args.expert_candidates):
    p.error(f"--expert-candidates: must be integers >= 1 (got {args.expert_candidates})")
  if args.controller_steps is not None and args.controller_steps < 1:
    p.error(f"--controller-steps: must be an integer >= 1 (got {args.controller_steps})")
  given = {
    "--expert-iterations": args.expert_iterations != [None],
    "--expert-candidates": args.expert_candidates != [None],
    "--controller-steps": args.controller_steps is not None,
  }
  for flag, set_ in given.items():
    if set_ and not args.expert_starts:
      p.error(f"{flag}: needs --expert-starts")
  logging.basicConfig(level=logging.INFO, format="%(message)s")  # the stages' messages, as the CLI prints them
  base = configs.replace(configs.MBMF_PRESETS[args.preset], **{"distill.dagger_rounds": 0})
  if args.eval_episodes is not None:
    base = configs.replace(base, eval_episodes=args.eval_episodes)
  try:
    variants = {v[0]: configs.replace(base, **configs.parse_overrides(v[1:])) for v in args.variant}
  except configs.ConfigError as e:
    p.error(f"--variant: {e}")
  args.out.mkdir(parents=True, exist_ok=True)
  expert = mbmf.Expert(args.mb_dir, args.run_index)
  lines = [f"# Clone study\n\n- command: `{' '.join(['python'] + sys.argv)}`"]
  lines.append(
    f"- expert: {args.mb_dir} (iteration {expert.iteration}, last MPC episode {expert.history[-1]['return_mean']:.1f})"
  )
  if args.label_episode != -1:
    episode = expert.iteration if args.label_episode is None else args.label_episode
    probe = label_probe(expert, episode, jax.random.PRNGKey(0))
    lines.append(
      f"- labels of iteration {episode}'s MPC episode: " + ", ".join(f"{k} {v:.4g}" for k, v in probe.items())
    )
    print(lines[-1], flush=True)
  controllers = []
  scored = expert
  if args.controller_steps is not None:  # a shorter rollout of the same planner and episodes
    scored = copy.copy(expert)  # the same loaded state; only the rollout's length differs
    scored.config = configs.replace(expert.config, **{"env.episode_length": args.controller_steps})
  for start in args.expert_starts:
    for n in args.expert_iterations:
      for k in args.expert_candidates:
        try:
          r = expert_by_start(scored, base, start, n, k)
        except configs.ConfigError as e:  # e.g. rounds for random shooting, which has none
          flag = "--expert-candidates" if e.field == "distill.label_candidates" else "--expert-iterations"
          p.error(f"{flag}: {e.message}")
        rounds = f", {n} rounds per plan" if n is not None else ""
        rounds += f", {k} candidates per round" if k is not None else ""
        steps = f" (their first {args.controller_steps} steps)" if args.controller_steps else ""
        upside = f", upside down {r['upside_down_share']:.0%} of the steps" if "upside_down_share" in r else ""
        lines.append(
          f"- the expert with {start} plans{rounds} on the evaluator's episodes{steps}: "
          f"{r['return_mean']:.1f} [{r['return_min']:.1f}, {r['return_max']:.1f}], "
          f"quartiles {r['return_q25']:.1f} / {r['return_median']:.1f} / {r['return_q75']:.1f}{upside}"
        )
        print(lines[-1], flush=True)
        controllers.append(
          {"start": start, "iterations": n or "", "candidates": k or "", "steps": args.controller_steps or "", **r}
        )
        reporting.write_metrics_csv(args.out / "controllers.csv", controllers)
  rows, expert_row = [], None
  for name, config in variants.items():
    if expert_row is not None:  # one expert evaluation serves every variant (the same evaluator)
      config = configs.replace(config, **{"distill.evaluate_expert": False})
    _, out, _ = dagger.distill(expert, config)
    expert_row = expert_row or next((r for r in out if r["stage"] == "expert"), None)
    rows += [{"variant": name, **r} for r in out if r["stage"] == "distill"]
    reporting.write_metrics_csv(
      args.out / "clone_study.csv", ([{"variant": "-", **expert_row}] if expert_row else []) + rows
    )
  if expert_row:
    lines.append(
      f"- the MPC expert on the evaluator's episodes: {expert_row['return_mean']:.1f} [{expert_row['return_min']:.1f}, {expert_row['return_max']:.1f}]"
    )
  lines += [
    "",
    "| variant | fields | labels | held-out action MSE | return | of the expert |",
    "| --- | --- | --- | --- | --- | --- |",
  ]
  for v, r in zip(args.variant, rows):
    frac = f"{r['return_mean'] / expert_row['return_mean']:.0%}" if expert_row else "-"
    lines.append(
      f"| {v[0]} | {' '.join(v[1:]) or '-'} | {r['samples']} | {r['val_mse']:.4f} | {r['return_mean']:.1f} | {frac} |"
    )
  (args.out / "clone_study.md").write_text("\n".join(lines) + "\n")
  print("\n".join(lines))


if __name__ == "__main__":
  main()
