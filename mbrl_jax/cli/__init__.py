"""`python -m mbrl_jax COMMAND ...`: a shell over `mbrl_jax.api`. It parses through one table of
options (`options`), calls the API (`commands`) and turns exceptions into exit codes here: a
ConfigError names its field, which becomes one line naming the option the user typed (exit 2); an
interrupt exits 130 with advice that works as printed; anything else exits 1 with one line (an
internal error's traceback in a file)."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import traceback
from typing import Optional, Sequence

from mbrl_jax import configs, distributed, interrupts, process, rundir
from mbrl_jax.cli.commands import COMMANDS, Command
from mbrl_jax.cli.options import EXIT_USAGE, UsageError, build_parser, resolve_config

__all__ = ["EXIT_USAGE", "Command", "UsageError", "build_parser", "configs", "main", "resolve_config"]


def main(argv: Optional[Sequence[str]] = None, exiting: bool = False) -> int:
  """The CLI. `exiting`: the process ends when this returns (`python -m mbrl_jax`): a second Ctrl-C
  quits at once (exit 130), also while the interpreter winds down after an interrupt; in-process
  callers get their signal handlers back."""
  process.choose_gl_backend()  # MuJoCo reads MUJOCO_GL at its first import, which later commands cause
  cmd, watch = Command(), interrupts.Watch(exit_on_second=exiting)
  watch.quit_hint = cmd.hint
  with contextlib.ExitStack() as stack:
    stack.enter_context(process.printed_logs())
    stack.enter_context(watch)
    try:
      argv = list(sys.argv[1:] if argv is None else argv)
      if argv[:2] == ["mbmf", "compare"]:  # `mbmf compare DIR...` (a run directory named compare: ./compare)
        argv = ["mbmf-compare", *argv[2:]]
      args = build_parser().parse_args(argv)
      return COMMANDS[args.command](args, cmd)
    except (UsageError, rundir.Busy, configs.ConfigError) as e:
      return _error(f"error: {cmd.usage(e) if isinstance(e, configs.ConfigError) else e}", EXIT_USAGE)
    except (interrupts.Interrupted, KeyboardInterrupt):
      return _interrupted(cmd, exiting, stack)
    except process.NoGL as e:
      return _error(f"error: {e}", 1)
    except FloatingPointError as e:  # a NaN / Inf where it happened; the last good checkpoint is kept
      # --resume would replay the same state and keys into the same NaN: say what helps instead.
      return _error(f"error: {e}; the run's last good checkpoint is kept (a resume repeats this: start a new run with a smaller --lr or fewer --epochs)", 1)  # fmt: skip
    except Exception as e:
      if interrupts.caused_by_interrupt(e):  # Ctrl-C inside a library that re-raised it as its own error
        return _interrupted(cmd, exiting, stack)
      return _failed(e, cmd, exiting)


def _error(text: str, code: int) -> int:
  print(f"mbrl_jax: {text}", file=sys.stderr)
  return code


def _failed(e: Exception, cmd: Command, exiting: bool) -> int:
  """Exit 1 with one line: a lost peer process, a file that cannot be written or read (disk full,
  permissions, a vanished directory), or an internal error, its traceback in a file."""
  lost = distributed.lost((e.__cause__ or e) if isinstance(e, OSError) else e)  # an OSError: a checkpoint's peer
  if isinstance(lost, distributed.ProcessLost):
    # Ending here skips JAX's shutdown barrier, which would wait for the lost process until its
    # heartbeat times out and then abort with pages of logs.
    _error(f"error: {lost}", 1)
    return _exit(1) if exiting else 1
  if isinstance(e, OSError):
    where = f" {e.filename}" if getattr(e, "filename", None) else (f" under {cmd.out}" if cmd.out else "")
    return _error(f"error: cannot write or read{where}: {e.strerror or e}; {cmd.hint(e)}", 1)
  fd, path = tempfile.mkstemp(prefix="mbrl_jax-error-", suffix=".txt")
  with os.fdopen(fd, "w") as f:
    traceback.print_exc(file=f)
  first = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
  return _error(f"internal error: {type(e).__name__}: {first} (traceback: {path})", 1)


def _exit(code: int) -> int:
  sys.stdout.flush()
  sys.stderr.flush()
  os._exit(code)


def _interrupted(cmd: Command, exiting: bool, stack: contextlib.ExitStack) -> int:
  """Prints the advice and returns 130; a process that ends here and must not wind down
  (`interrupts.exit_at_once`) ends at once, everything being committed and closed by now."""
  if exiting:
    stack.pop_all()  # the watch stays: a second signal still quits at once
  print(f"interrupted; {cmd.hint()}", file=sys.stderr)
  return _exit(interrupts.EXIT_CODE) if exiting and interrupts.exit_at_once() else interrupts.EXIT_CODE
