"""The settings a program makes once for its whole process, by explicit calls (never at import).

`choose_gl_backend`: MuJoCo reads MUJOCO_GL once, when it is first imported, so this runs before
this project imports mujoco (the CLI's start, env construction, rendering). A program that imports
mujoco or brax itself before mbrl_jax should call `mbrl_jax.setup_gl()` first (or set MUJOCO_GL)
to render. `setup_jax`: what the CLI sets for a command (the compilation cache, quiet absl).
`printed_logs`: the library's log records on stdout while a block runs, as the CLI shows them.
"""

import contextlib
import ctypes.util
import logging
import os
import sys
from pathlib import Path


class NoGL(RuntimeError):
  """No offscreen OpenGL context can be made here; the message says how to get one."""


def choose_gl_backend() -> str:
  """Sets MUJOCO_GL, unless the user did, to a headless backend whose library is present: EGL with
  an NVIDIA driver, else OSMesa (Debian's libosmesa6), else EGL, else 'disable'.

  'disable' keeps `import mujoco` working on a machine with no GL library at all (a bare GPU
  image): simulation needs none, and `render.check_gl` then explains how to get one.
  """
  if "MUJOCO_GL" not in os.environ:
    nvidia = os.path.exists("/proc/driver/nvidia") or os.path.exists("/usr/local/nvidia")
    egl, osmesa = ctypes.util.find_library("EGL"), ctypes.util.find_library("OSMesa")
    if egl and (nvidia or not osmesa):
      os.environ["MUJOCO_GL"] = "egl"
    elif osmesa:
      os.environ["MUJOCO_GL"] = "osmesa"
    else:
      os.environ["MUJOCO_GL"] = "disable"
  if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
  return os.environ["MUJOCO_GL"]


def setup_jax() -> None:
  """JAX's persistent compilation cache (MBRL_JAX_CACHE, empty for none; default
  ~/.cache/mbrl_jax/xla), Orbax's absl lines off the terminal (their errors reach the user as one
  line), and mujoco.mjx imported first without its notice about the optional Warp backend."""
  for name in ("absl", "asyncio"):  # asyncio: Orbax's failed writes, reported again at exit
    logging.getLogger(name).setLevel(logging.CRITICAL)
  from mbrl_jax.envs import core

  core.import_mjx()
  import jax

  cache = os.environ.get("MBRL_JAX_CACHE", str(Path.home() / ".cache" / "mbrl_jax" / "xla"))
  if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@contextlib.contextmanager
def printed_logs():
  """The library's log records (INFO and up: progress lines, notices) printed on stdout, bare, while
  the block runs, as the CLI prints them (`with mbrl_jax.process.printed_logs(): mbrl_jax.train(...)`
  in a notebook); the logger is as it was afterwards (it does not propagate meanwhile, so each
  line prints once)."""
  handler, logger = logging.StreamHandler(sys.stdout), logging.getLogger("mbrl_jax")
  handler.setFormatter(logging.Formatter("%(message)s"))
  saved = logger.level, logger.propagate
  logger.addHandler(handler)
  logger.setLevel(logging.INFO)
  logger.propagate = False
  try:
    yield
  finally:
    logger.removeHandler(handler)
    logger.setLevel(saved[0])  # setLevel, not the attribute: it clears the child loggers' cached levels
    logger.propagate = saved[1]
