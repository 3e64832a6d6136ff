"""Videos of a run's gait: the MJX episode's positions replayed into CPU MuJoCo and rendered offscreen.

An iteration's MPC episode is re-simulated bit for bit: the model of checkpoint N and the PRNG key
of checkpoint N-1 go through the same jitted `collect` that produced iteration N, and its qpos per
step is replayed into `sys.mj_model` with `mujoco.Renderer` (camera tracking the torso). The
replayed return is printed next to the recorded one so a mismatch would show.

Rendering needs an OpenGL backend: `MUJOCO_GL=egl` on a GPU machine, `MUJOCO_GL=osmesa` with
Debian's `libosmesa6` on a CPU (`mbrl_jax._gl.choose_gl_backend` picks one when a command or
`render_*` starts, before MuJoCo's first import; importing the package changes nothing).
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

logger = logging.getLogger(__name__)

GL_HINT = (
  "install Debian's libosmesa6 (apt-get install libosmesa6) and set MUJOCO_GL=osmesa, or use MUJOCO_GL=egl on a GPU"
)


def check_gl() -> Optional[str]:
  """None if an offscreen context can be made, else a one-line reason with the fix."""
  from mbrl_jax.process import choose_gl_backend

  choose_gl_backend()  # before mujoco's first import, which reads MUJOCO_GL
  try:
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    with mujoco.Renderer(model, 8, 8) as r:
      r.render()
  except Exception as e:  # any GL failure: missing library, no display, bad MUJOCO_GL
    return f"rendering unavailable with MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({type(e).__name__}: {e}); {GL_HINT}"
  return None


def _run_config(run_dir: Path, steps: Optional[int]):
  """The MBRLConfig of a run directory; ConfigError naming `run_dir` or `steps` where they are wrong."""
  from mbrl_jax.configs import ConfigError, MBRLConfig

  if not (run_dir / "config.json").is_file() or not (run_dir / "checkpoints").is_dir():
    raise ConfigError("run_dir", f"{run_dir} is not a run directory (needs config.json and checkpoints/)")
  config = MBRLConfig.from_json((run_dir / "config.json").read_text())
  if steps is not None and not 1 <= steps <= config.env.episode_length:
    raise ConfigError("steps", f"must be in [1, {config.env.episode_length}] (the run's episode length)", steps)
  return config


class Episode(NamedTuple):
  qpos: np.ndarray  # [L + 1, nq]: the episode's L steps (T where it did not end early)
  replayed_return: float
  recorded_return: Optional[tuple]  # (mean, min, max) over the iteration's episodes, from the checkpoint
  iteration: int
  seed: int


def replay_mpc_episode(run_dir: Path, iteration: Optional[int] = None, env_index: int = 0) -> Episode:
  """Re-simulates iteration N's MPC episode of the run's first seed (N = last iteration by default)."""
  import jax

  from mbrl_jax import checkpoint, configs, layout, mbrl, rollout
  from mbrl_jax.checkpoint import Checkpointer
  from mbrl_jax.configs import MBRLConfig

  run_dir = Path(run_dir)
  config = MBRLConfig.from_json((run_dir / "config.json").read_text())
  ckpt = Checkpointer(run_dir / "checkpoints")
  try:
    steps = ckpt.all_steps()
    done = [s for s in steps if s >= 1 and s - 1 in steps]
    if not done:
      raise configs.ConfigError("run_dir", f"{run_dir} has no completed MPC iteration to render (checkpoints: {steps})")
    iteration = max(done) if iteration is None else iteration
    if iteration not in done:
      raise configs.ConfigError("iteration", f"must be one of {done} (iteration 0 is random data)", iteration)
    # The stages the iteration ran with (those of a run extended since have a bigger D_RL).
    m = checkpoint.step_stages(ckpt.restore_metrics(iteration), mbrl.make_mbrl(configs.program_config(config)))
    (state, _), meta = checkpoint.restore_runs(ckpt, iteration, m)
    seeds = meta["seeds"]
    (_, key_before), _ = checkpoint.restore_runs(ckpt, iteration - 1, m)
  finally:
    ckpt.close()
  _, (_, collect_key, _) = mbrl.next_iteration_keys(key_before)
  # The very program (and jit) the run's MPC stage ran, so a render in the run's process compiles nothing.
  result = layout.batched_stages(m, layout.run_mesh(len(seeds))).collect(state, collect_key)
  if not 0 <= env_index < result.qpos.shape[2]:
    raise ValueError(f"env_index must be in [0, {result.qpos.shape[2]})")
  # One run's episodes [T, N]; an episode that ended early counts and shows its own steps only.
  transitions = jax.tree.map(lambda x: x[0], result.transitions)
  replayed = float(rollout.episode_returns(transitions)[env_index])
  length = int(rollout.episode_lengths(transitions)[env_index])
  recorded = None
  rows = meta["histories"][0]
  if iteration < len(rows):
    recorded = (rows[iteration]["return_mean"], rows[iteration]["return_min"], rows[iteration]["return_max"])
  return Episode(
    qpos=np.asarray(result.qpos[0, : length + 1, env_index]),
    replayed_return=replayed,
    recorded_return=recorded,
    iteration=iteration,
    seed=seeds[0],
  )


def render_frames(
  mj_model, qpos: np.ndarray, width: int = 320, height: int = 240, camera: Optional[str] = None
) -> list:
  """qpos [T, nq] -> T frames [height, width, 3] uint8, each after mj_forward of that position.

  camera: a camera of the model; None: its "track" camera where it has one (brax's locomotion
  bodies), else MuJoCo's free camera framing the whole model (InvertedPendulum, a user's body)."""
  import mujoco

  if camera is None:
    camera = "track" if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0 else -1
  data = mujoco.MjData(mj_model)
  frames = []
  with mujoco.Renderer(mj_model, height, width) as renderer:
    for q in qpos:
      data.qpos[:] = q
      mujoco.mj_forward(mj_model, data)
      renderer.update_scene(data, camera=camera)
      frames.append(renderer.render().copy())
  return frames


def write_videos(
  frames: list, mp4_path: Path, gif_path: Optional[Path], fps: float, gif_seconds: float = 6.0, gif_width: int = 200
) -> None:
  """MP4 of every frame at `fps`; a small GIF (every 2nd frame, first `gif_seconds`) for READMEs."""
  import imageio.v2 as imageio
  from PIL import Image

  with warnings.catch_warnings():
    # JAX warns at every os.fork(); imageio's ffmpeg is a fork + exec, which runs none of JAX's threads.
    warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
    imageio.mimwrite(mp4_path, frames, fps=fps, codec="libx264", macro_block_size=8, ffmpeg_log_level="error")
  if gif_path is not None:
    n = min(len(frames), int(gif_seconds * fps))
    h, w = frames[0].shape[:2]
    size = (gif_width, int(round(h * gif_width / w)))
    images = [Image.fromarray(f).resize(size, Image.BILINEAR) for f in frames[:n:2]]
    images[0].save(gif_path, save_all=True, append_images=images[1:], duration=int(2000 / fps), loop=0, optimize=True)


def render_run(
  run_dir: Path,
  iteration: Optional[int] = None,
  steps: Optional[int] = None,
  width: int = 320,
  height: int = 240,
  episode: Optional["Episode"] = None,
) -> tuple:
  """Writes RUN_DIR/videos/mpc_iterN.mp4 and .gif; returns their paths.

  episode: the iteration's `replay_mpc_episode`, where the caller has it already (the replay
  re-simulates the whole MPC episode)."""
  from mbrl_jax import envs

  run_dir = Path(run_dir)
  config = _run_config(run_dir, steps)
  episode = replay_mpc_episode(run_dir, iteration) if episode is None else episode
  recorded = (
    ""
    if episode.recorded_return is None
    else (" (recorded for that iteration: mean {:.1f}, min {:.1f}, max {:.1f})".format(*episode.recorded_return))
  )
  logger.info(
    f"replayed iteration {episode.iteration} MPC episode of seed {episode.seed}: return "
    f"{episode.replayed_return:.1f}{recorded}"
  )
  qpos = episode.qpos[: (steps + 1) if steps else None]
  env = envs.make_env(config.env)
  frames = render_frames(env.mj_model, qpos, width, height)
  out = run_dir / "videos"
  out.mkdir(exist_ok=True)
  mp4, gif = out / f"mpc_iter{episode.iteration}.mp4", out / f"mpc_iter{episode.iteration}.gif"
  write_videos(frames, mp4, gif, fps=1.0 / float(env.dt))
  return mp4, gif


def render_policy(
  run_dir: Path, stage: str, steps: Optional[int] = None, width: int = 320, height: int = 240, seed: int = 0
) -> tuple:
  """Writes RUN_DIR/mbmf/videos/<stage>.mp4 and .gif: one episode of an MB-MF stage's policy
  (mode actions); returns their paths."""
  import jax

  from mbrl_jax import envs, mbmf, mbmf_dir

  run_dir = Path(run_dir)
  env_config = _run_config(run_dir, steps).env
  config, params = mbmf_dir.load_policy(run_dir / "mbmf", stage)
  ret, qpos = mbmf.policy_episode(env_config, config, params, jax.random.PRNGKey(seed))
  logger.info(f"{stage} policy episode (seed {seed}): return {float(ret):.1f}")
  qpos = np.asarray(qpos)[: (steps + 1) if steps else None]
  env = envs.make_env(env_config)
  frames = render_frames(env.mj_model, qpos, width, height)
  out = run_dir / "mbmf" / "videos"
  out.mkdir(parents=True, exist_ok=True)
  mp4, gif = out / f"{stage}.mp4", out / f"{stage}.gif"
  write_videos(frames, mp4, gif, fps=1.0 / float(env.dt))
  return mp4, gif


def render(
  run_dir: "Path | str", policy: str = "mpc", iteration: Optional[int] = None, steps=None, width=320, height=240
) -> tuple:
  """An MPC episode (`policy` 'mpc', of `iteration`) or an MB-MF stage's policy, the run directory
  held (rundir.lock) meanwhile; returns the MP4 and GIF paths (process.NoGL without OpenGL)."""
  import contextlib

  from mbrl_jax import rundir
  from mbrl_jax.configs import ConfigError
  from mbrl_jax.process import NoGL

  if policy != "mpc" and iteration is not None:
    raise ConfigError("iteration", "is an MPC episode's: only with policy 'mpc'", iteration)
  for name, value, low in (
    ("width", width, 16),
    ("height", height, 16),
    ("iteration", iteration, 1),
    ("steps", steps, 1),
  ):
    if not (value is None and low == 1) and (not isinstance(value, int) or value < low):
      raise ConfigError(name, f"must be an integer >= {low}", value)
  problem = check_gl()  # after the arguments' checks: a bad value is exit 2 on any machine
  if problem:
    raise NoGL(problem)
  run_dir = Path(run_dir)
  with rundir.lock(run_dir) if run_dir.is_dir() else contextlib.nullcontext():
    if policy == "mpc":
      return render_run(run_dir, iteration, steps, width, height)
    return render_policy(run_dir, policy, steps, width, height)


def render_last(run_dir: "Path | str") -> list:
  """The last iteration's MPC episode as video (a finished `train`'s), or, without an OpenGL
  backend, a one-line notice and nothing."""
  problem = check_gl()
  if problem:
    logger.info(f"note: no video: {problem}")
    return []
  logger.info("rendering the last iteration's MPC episode ...")
  return list(render(run_dir))
