"""The command line: `python -m mbrl_jax run|sweep|mbmf|render ...`, a shell over `mbrl_jax.api`.

It parses and turns options into config fields through one table (`options.RUN_OPTIONS`,
`MBMF_OPTIONS`), calls the API (`commands`) and turns exceptions into exit codes here. Every check
is the library's: a `ConfigError` names its field, which becomes one line naming the option the user
typed (exit 2); an interrupt exits 130 with advice that works as printed; anything else exits 1 with
its traceback in a file.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from pathlib import Path
from typing import Optional, Sequence

from mbrl_jax import configs, interrupts, rundir
from mbrl_jax.cli.commands import COMMANDS, _Command, _messages, setup_jax
from mbrl_jax.cli.options import (
  EXIT_USAGE,
  MBMF_OPTIONS,
  RUN_OPTIONS,
  Option,
  ScriptParser,
  UsageError,
  build_parser,
  resolve_config,
  resolve_mbmf_config,
)

__all__ = [
  "EXIT_USAGE",
  "MBMF_OPTIONS",
  "RUN_OPTIONS",
  "Option",
  "ScriptParser",
  "UsageError",
  "build_parser",
  "configs",
  "main",
  "resolve_config",
  "resolve_mbmf_config",
  "setup_jax",
]


def main(argv: Optional[Sequence[str]] = None, exiting: bool = False) -> int:
  """The CLI. `exiting`: the process ends when this returns (`python -m mbrl_jax`): a second Ctrl-C
  quits at once (exit 130), also while the interpreter winds down after an interrupt;
  in-process callers get their signal handlers back."""
  from mbrl_jax._gl import choose_gl_backend

  choose_gl_backend()  # MuJoCo reads MUJOCO_GL at its first import, which later commands cause
  cmd = _Command(interrupts.Watch(exit_on_second=exiting))
  cmd.watch.quit_hint = cmd.hint
  with contextlib.ExitStack() as stack:
    stack.enter_context(_messages())
    stack.enter_context(cmd.watch)
    return _dispatch(argv, exiting, stack, cmd)


def _error(text: str) -> None:
  print(f"mbrl_jax: {text}", file=sys.stderr)


def _dispatch(argv, exiting: bool, stack: contextlib.ExitStack, cmd: _Command) -> int:
  try:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["mbmf", "compare"]:  # `mbmf compare DIR...` (a run directory named compare: ./compare)
      argv = ["mbmf-compare", *argv[2:]]
    args = build_parser().parse_args(argv)
    return COMMANDS[args.command](args, cmd)
  except (UsageError, rundir.Busy) as e:
    _error(f"error: {e}")
    return EXIT_USAGE
  except (interrupts.Interrupted, KeyboardInterrupt):
    return _interrupted(cmd, exiting, stack)
  except FloatingPointError as e:  # a NaN / Inf where it happened; the last good checkpoint is kept
    # --resume would replay the same state and keys into the same NaN: say what helps instead.
    _error(
      f"error: {e}; the run's last good checkpoint is kept (a resume repeats this: start a new run with a smaller --lr or fewer --epochs)"
    )
    return 1
  except OSError as e:  # disk full, permissions, a vanished directory
    where = f" {e.filename}" if getattr(e, "filename", None) else (f" under {cmd.out}" if cmd.out else "")
    _error(f"error: cannot write or read{where}: {e.strerror or e}; {cmd.hint()}")
    return 1
  except Exception as e:  # an internal error: one line, the traceback in a file
    if _caused_by_interrupt(e):  # Ctrl-C landed inside a library that re-raised it as its own error
      return _interrupted(cmd, exiting, stack)
    first = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
    _error(f"internal error: {type(e).__name__}: {first} (traceback: {_save_traceback()})")
    return 1


def _interrupted(cmd: _Command, exiting: bool, stack: contextlib.ExitStack) -> int:
  """What an interrupted command prints and returns (130). In a process that ends here the watch
  stays installed, so a signal during the wind-down (which waits for a background compilation)
  ends it at once with 130, as the first notice promised."""
  if exiting:  # the watch stays: a second signal quits at once (exit 130), as its notice says
    stack.pop_all()
  print(f"interrupted; {cmd.hint()}", file=sys.stderr)
  if exiting and any(t.name.startswith("compile-ahead") and t.is_alive() for t in threading.enumerate()):
    print("(exits once a background compilation finishes; Ctrl-C again quits at once)", file=sys.stderr)
  return interrupts.EXIT_CODE


def _caused_by_interrupt(e: BaseException) -> bool:
  """Whether `e` comes from Ctrl-C in a caller without a watch: a KeyboardInterrupt in its chain."""
  seen = set()
  while e is not None and id(e) not in seen:
    if isinstance(e, (KeyboardInterrupt, interrupts.Interrupted)):
      return True
    seen.add(id(e))
    e = e.__cause__ or e.__context__
  return False


def _save_traceback() -> Path:
  import tempfile
  import traceback

  fd, path = tempfile.mkstemp(prefix="mbrl_jax-error-", suffix=".txt")
  with os.fdopen(fd, "w") as f:
    traceback.print_exc(file=f)
  return Path(path)
