"""Picks MuJoCo's headless OpenGL backend. MuJoCo reads MUJOCO_GL once, when it is first imported
(brax imports it), so `mbrl_jax/__init__.py` calls this before anything else."""
import ctypes.util
import os


def choose_gl_backend() -> str:
  """Sets MUJOCO_GL, unless the user did, to a headless backend that is present: EGL with an NVIDIA
  driver, else OSMesa (Debian's libosmesa6), else EGL."""
  if "MUJOCO_GL" not in os.environ:
    nvidia = os.path.exists("/proc/driver/nvidia") or os.path.exists("/usr/local/nvidia")
    os.environ["MUJOCO_GL"] = "osmesa" if (not nvidia and ctypes.util.find_library("OSMesa")) else "egl"
  if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
  return os.environ["MUJOCO_GL"]
