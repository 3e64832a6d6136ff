"""Whether HalfCheetah runs on its back: the share of steps with the torso upside down (the cosine
of its pitch, observation 1, below 0) in a distilled policy's episodes and in a distillation's data.

    python experiments/upside_down.py --policy runs/clone --episodes 4
    python experiments/upside_down.py --policy runs/clone --episodes 64 --eval-seed 0
    python experiments/upside_down.py --labels runs/clone/labels/round6.npz --episode-length 1000

`--policy MBMF_DIR`: the distilled policy of an `mbmf --stages distill` directory, over E episodes
of its mode actions (`mbmf.policy_episode`, keys 100, 101, ...): each one's return, its
upside-down share and the first step upside down. With `--eval-seed S` the E episodes are instead
the one evaluator's, from seed S's start states (those of every MB-MF row), in one batch: how many
never turn over, the quartiles of the first upside-down step, and the mean return of the episodes
that stay upright and of those that turn over. `--labels FILE`: a distillation's data
(OUT/labels/roundK.npz): the share over its states, and by consecutive blocks of
`--episode-length` states. A labelled rollout stores its states step by step across its episodes,
so a block of a DAgger round holds steps of all of that round's episodes. Where the file's data
starts from the label planner's own episodes (`distill.teacher_episodes`), each of those episodes
is given too: whether it turns over, the first step upside down, its mean forward velocity.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
from _script import ScriptParser

from mbrl_jax import distill as distill_lib
from mbrl_jax import envs, evaluator, mbmf, mbmf_dir
from mbrl_jax.configs import MBRLConfig
from mbrl_jax.envs import halfcheetah

XVEL = halfcheetah.XVEL  # the observation of the root's forward velocity
PITCH = envs.get_pitch_index("halfcheetah")  # the torso's pitch


def upside_down(pitch) -> np.ndarray:
  """Which steps of a pitch array (radians, any shape) have the torso upside down."""
  return np.cos(np.asarray(pitch)) < 0


def first_upside_down(down) -> np.ndarray:
  """down [T, E] -> [E]: each episode's first step upside down, T where it never is."""
  down = np.asarray(down)
  return np.where(down.any(axis=0), np.argmax(down, axis=0), down.shape[0])


def _halfcheetah_policy(path: Path):
  config, params = mbmf_dir.load_policy(path, "distill")
  env_config = MBRLConfig.from_dict(json.loads((path / "expert.json").read_text())["run"]).env
  if env_config.name != "halfcheetah":
    raise SystemExit(f"--policy: {path} is {env_config.name}'s; the pitch is HalfCheetah's observation 1")
  return config, params, env_config


def evaluator_summary(path: Path, episodes: int, eval_seed: int) -> dict:
  """The distilled policy on the evaluator's `episodes` episodes of seed `eval_seed`: its mean
  return, how many episodes never turn over, the quartiles of the first upside-down step, and
  the mean return of the upright and of the turned episodes (NaN where there are none)."""
  config, params, env_config = _halfcheetah_policy(path)
  env = envs.make_env(env_config)
  networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  evaluate = jax.jit(evaluator.make_evaluator(env, networks, env_config.episode_length, episodes))
  ev = evaluate(params, evaluator.eval_key(dataclasses.replace(config, seed=eval_seed)))
  returns, first = np.asarray(ev.returns), first_upside_down(upside_down(np.asarray(ev.obs)[..., PITCH]))
  upright = first == env_config.episode_length
  mean = lambda x: float(x.mean()) if x.size else float("nan")  # noqa: E731
  return {
    "return": float(returns.mean()),
    "never_upside_down": int(upright.sum()),
    "first_upside_down_q25_median_q75": tuple(float(q) for q in np.percentile(first, [25, 50, 75])),
    "return_upright": mean(returns[upright]),
    "return_turned": mean(returns[~upright]),
  }


def teacher_rows(labels: Path, episode_length: int) -> list:
  """[{upside_down, first_upside_down, velocity}] of the label planner's own episodes at the start
  of a labels file (its meta's `teacher_episodes`, stored step by step: row t * E + e is episode
  e's step t); [] where its data started elsewhere or is another body's (a terminating body's
  episodes have lengths of their own)."""
  with np.load(labels) as f:
    obs, meta = f["obs"], json.loads(str(f["meta"]))
  e = int(meta.get("teacher_episodes") or 0)
  if meta.get("env") != "halfcheetah" or not e or meta.get("labels_from") or obs.shape[0] < e * episode_length:
    return []
  steps = obs[: e * episode_length].reshape(episode_length, e, -1)
  first = first_upside_down(upside_down(steps[..., PITCH]))
  return [
    {"upside_down": bool(t < episode_length), "first_upside_down": int(t), "velocity": float(v)}
    for t, v in zip(first, steps[..., XVEL].mean(axis=0))
  ]


def policy_rows(path: Path, episodes: int) -> list:
  """[{return, upside_down_share, first_upside_down}] of `episodes` episodes of the distilled policy."""
  config, params, env_config = _halfcheetah_policy(path)
  rows = []
  for i in range(episodes):
    ret, qpos = mbmf.policy_episode(env_config, config, params, jax.random.PRNGKey(100 + i))
    down = upside_down(np.asarray(qpos)[:, 2])  # qpos: rootx, rootz, rooty, ...
    first = int(np.argmax(down)) if down.any() else None
    rows.append({"return": float(ret), "upside_down_share": float(down.mean()), "first_upside_down": first})
  return rows


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("--policy", type=Path, help="an MB-MF directory with a distill stage")
  p.add_argument("--episodes", type=int, default=4)
  p.add_argument("--labels", type=Path, help="a distillation's OUT/labels/roundK.npz")
  p.add_argument("--episode-length", type=int, default=1000)
  p.add_argument("--eval-seed", type=int, help="--policy on the evaluator's episodes of this seed")
  args = p.parse_args()
  if args.policy is None and args.labels is None:
    p.error("give --policy, --labels or both")
  if args.episodes < 1 or args.episode_length < 1:
    p.error("--episodes and --episode-length: must be integers >= 1")
  if args.policy is not None and args.eval_seed is not None:
    r = evaluator_summary(args.policy, args.episodes, args.eval_seed)
    q = " / ".join(f"{x:.0f}" for x in r["first_upside_down_q25_median_q75"])
    print(
      f"{args.policy} on the evaluator's {args.episodes} episodes of seed {args.eval_seed}: return {r['return']:.1f}; "
      f"never upside down in {r['never_upside_down']}; first step upside down (quartiles) {q}; "
      f"return upright {r['return_upright']:.1f}, turned over {r['return_turned']:.1f}"
    )
  elif args.policy is not None:
    for i, r in enumerate(policy_rows(args.policy, args.episodes)):
      print(
        f"episode {i}: return {r['return']:.1f}, upside down on {r['upside_down_share']:.0%} of the steps, "
        f"first at step {r['first_upside_down']}"
      )
  if args.labels is not None:
    with np.load(args.labels) as f:
      obs = f["obs"]
    down = upside_down(obs[:, PITCH])
    blocks = [f"{down[i : i + args.episode_length].mean():.0%}" for i in range(0, len(down), args.episode_length)]
    print(f"{args.labels}: {len(down)} states, upside down {down.mean():.1%}; by block: {' '.join(blocks)}")
    for i, r in enumerate(teacher_rows(args.labels, args.episode_length)):
      turned = f"upside down from step {r['first_upside_down']}" if r["upside_down"] else "never upside down"
      print(f"the label planner's episode {i}: {turned}, mean forward velocity {r['velocity']:.2f}")


if __name__ == "__main__":
  main()
