"""Picks MuJoCo's headless OpenGL backend. MuJoCo reads MUJOCO_GL once, when it is first imported,
so this runs before this project imports mujoco: from the CLI's start, env construction and
rendering (explicit calls, not at import). A program that imports mujoco or brax itself before
mbrl_jax should call `mbrl_jax.setup_gl()` first (or set MUJOCO_GL) to render."""

import ctypes.util
import os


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
