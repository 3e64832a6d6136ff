"""Whether HalfCheetah runs on its back: the share of steps with the torso upside down (the cosine
of its pitch, observation 1, below 0) in a distilled policy's episodes and in a distillation's data.

    python experiments/upside_down.py --policy runs/clone --episodes 4
    python experiments/upside_down.py --labels runs/clone/labels/round6.npz --episode-length 1000

`--policy MBMF_DIR`: the distilled policy of an `mbmf --stages distill` directory, over E episodes
of its mode actions (`mbmf.policy_episode`, keys 100, 101, ...): each one's return, its
upside-down share and the first step upside down. `--labels FILE`: a distillation's data
(OUT/labels/roundK.npz): the share over its states, and by consecutive blocks of
`--episode-length` states (the expert's episodes, then DAgger's, in the order they were added).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
from _script import ScriptParser

from mbrl_jax import mbmf, mbmf_dir
from mbrl_jax.configs import MBRLConfig


def upside_down(pitch) -> np.ndarray:
  """Which steps of a pitch array (radians, any shape) have the torso upside down."""
  return np.cos(np.asarray(pitch)) < 0


def policy_rows(path: Path, episodes: int) -> list:
  """[{return, upside_down_share, first_upside_down}] of `episodes` episodes of the distilled policy."""
  config, params = mbmf_dir.load_policy(path, "distill")
  env_config = MBRLConfig.from_dict(json.loads((path / "expert.json").read_text())["run"]).env
  if env_config.name != "halfcheetah":
    raise SystemExit(f"--policy: {path} is {env_config.name}'s; the pitch is HalfCheetah's observation 1")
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
  args = p.parse_args()
  if args.policy is None and args.labels is None:
    p.error("give --policy, --labels or both")
  if args.episodes < 1 or args.episode_length < 1:
    p.error("--episodes and --episode-length: must be integers >= 1")
  if args.policy is not None:
    for i, r in enumerate(policy_rows(args.policy, args.episodes)):
      print(
        f"episode {i}: return {r['return']:.1f}, upside down on {r['upside_down_share']:.0%} of the steps, "
        f"first at step {r['first_upside_down']}"
      )
  if args.labels is not None:
    with np.load(args.labels) as f:
      obs = f["obs"]
    down = upside_down(obs[:, 1])
    blocks = [f"{down[i : i + args.episode_length].mean():.0%}" for i in range(0, len(down), args.episode_length)]
    print(f"{args.labels}: {len(down)} states, upside down {down.mean():.1%}; by block: {' '.join(blocks)}")


if __name__ == "__main__":
  main()
