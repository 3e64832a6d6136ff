"""A run directory has one owner at a time, and its small files are replaced atomically.

`lock(path)` takes an exclusive `fcntl.flock` on `path/.lock` for as long as the `with` block runs
(the OS drops it when the process dies, so a killed run never leaves a stale lock). A second
process gets `Busy`, naming the holder's pid, before it writes anything of its own.
`write_text` / `replace_with` write to a temporary file beside the target and rename it over, so
a reader (or a crash) never sees half a file.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
from pathlib import Path
from typing import Callable, Iterator

LOCK_NAME = ".lock"
RUN_FILES = ("config.json", "metrics.csv", "reward.png", "checkpoints")
EXPERT_RECORD = "expert.json"  # what an MB-MF directory records of its expert (`expert.Expert.record`)


def is_mbmf_dir(directory: Path) -> bool:
  """Whether `directory` is an MB-MF directory (its expert's record, no MB checkpoints of its own)."""
  return (Path(directory) / EXPERT_RECORD).is_file() and not (Path(directory) / "checkpoints").exists()


class Busy(Exception):
  """Another process holds the run directory."""


@contextlib.contextmanager
def lock(directory: Path, name: str = LOCK_NAME) -> Iterator[Path]:
  """Holds `directory`'s lock (creating the directory if needed); raises Busy if another process has
  it. `name`: the lock of one process of several (each holds its own; the first also cleans up)."""
  directory = Path(directory)
  directory.mkdir(parents=True, exist_ok=True)
  path = directory / name
  fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
  try:
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
      if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
        raise
      holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
      raise Busy(
        f"{directory} is in use by another mbrl_jax process (pid {holder}); wait for it or pick another directory"
      ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    for stale in directory.glob(".*.tmp") if name == LOCK_NAME else ():  # left by a process killed mid-write
      stale.unlink(missing_ok=True)
    yield directory
  finally:
    os.close(fd)  # releases the lock


def run_files(directory: Path) -> list:
  """The run's own files present in `directory` (what makes it hold part of a run)."""
  directory = Path(directory)
  return [name for name in RUN_FILES if (directory / name).exists()]


def replace_with(path: Path, write: Callable[[Path], None]) -> None:
  """Calls write(tmp) for a temporary path beside `path`, then renames it over `path`."""
  path = Path(path)
  tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
  try:
    write(tmp)
    with open(tmp, "rb+") as f:  # on disk before the rename, so a crash leaves the old or the new file
      os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
      os.fsync(dir_fd)
    finally:
      os.close(dir_fd)
  finally:
    if tmp.exists():
      tmp.unlink()


def write_text(path: Path, text: str) -> None:
  replace_with(path, lambda tmp: tmp.write_text(text))


def committed_steps(checkpoints: Path) -> list:
  """The committed checkpoint steps under `checkpoints` (Orbax renames a step's temporary directory
  to its number only once the write is complete)."""
  checkpoints = Path(checkpoints)
  if not checkpoints.is_dir():
    return []
  return sorted(int(p.name) for p in checkpoints.iterdir() if p.name.isdigit())


def advice(directory, kind: str = "run", error: BaseException | None = None) -> str:
  """What the user can do next with the directory of an interrupted or failed command (`kind`:
  run, sweep, mbmf, mbpo, render or evaluate; `error`: what failed, if anything), from what is on disk."""
  if directory is None:
    return "nothing was written"
  if kind == "render" and getattr(error, "errno", None) in (errno.EACCES, errno.EPERM, errno.EROFS):
    return f"render writes {directory}/videos and locks {directory}: it must be writable (a copy renders the same)"
  if kind in ("render", "evaluate"):
    return f"{kind} changes nothing of the run: the same command {kind}s again"
  if kind == "sweep":
    return "the same command continues the sweep"
  if kind == "mbpo":  # --resume of a run with nothing committed starts it over in place
    started = (Path(directory) / "config.json").is_file()
    return f"continue with --resume --out {directory}" if started else "nothing was written"
  if kind == "mbmf":
    return "the same command continues (finished stages are reused)"
  directory = Path(directory)
  committed = committed_steps(directory / "checkpoints")
  try:
    iterations = json.loads((directory / "config.json").read_text())["iterations"]
  except (OSError, ValueError, KeyError, TypeError):
    iterations = float("inf")
  if committed and committed[-1] >= iterations:
    return f"the run is complete (all {committed[-1]} iterations committed in {directory})"
  if committed:
    return f"continue with --resume --out {directory}"
  if not directory.exists():  # the API removed what the start wrote
    return f"nothing was committed and {directory} was removed; run the command again to start over"
  return f"nothing was committed; run the command again to start over in {directory}"


def remove_uncommitted(directory: Path, remove_dir: bool = False) -> None:
  """Removes a run's files from a directory that holds nothing committed (a start interrupted or
  killed before its first checkpoint); with `remove_dir`, the directory too if nothing else is left.
  Refuses (ValueError) where a committed checkpoint exists."""
  import shutil

  directory = Path(directory)
  if committed_steps(directory / "checkpoints"):
    raise ValueError(f"out: {directory} holds committed checkpoints; nothing removed")
  for name in RUN_FILES:
    path = directory / name
    if path.is_dir():
      shutil.rmtree(path)
    elif path.exists():
      path.unlink()
  if remove_dir:
    (directory / LOCK_NAME).unlink(missing_ok=True)  # the flock holder may still hold it: harmless
    try:
      directory.rmdir()
    except OSError:  # something else is in it: leave it
      pass
