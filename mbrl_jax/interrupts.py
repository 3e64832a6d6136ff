"""Ctrl-C and SIGTERM as a request to stop at a run's next safe point.

Python runs a signal handler on the main thread between two bytecodes, wherever those are: also
inside a garbage-collector callback (jaxlib registers one), where an exception that the handler
raises is printed as "Exception ignored in ..." and dropped, so a handler that raises
KeyboardInterrupt can lose the user's Ctrl-C and let an interrupted command exit 0. The handler
here raises nothing: it records the signal, and the run calls `Watch.check()` at its safe points
(after each stage call, after a checkpoint has committed, while it waits for compilation), which
raises `Interrupted` there, with every committed checkpoint intact.

A stage that is running when the signal comes runs to its end first (XLA cannot be stopped in the
middle of a program). So that the user is not left guessing meanwhile, a thread reading the signal
wake-up fd (written by CPython's C-level handler the moment the signal arrives, even while the main
thread is inside XLA) prints at once what is being finished. With `exit_on_second=True` (the
`python -m mbrl_jax` process) a second signal ends the process at once with exit code 130:
checkpoints are written to a temporary directory and renamed, so the committed ones survive that.

Only `Watch.__enter__` / `__exit__` touch process-wide state (the signal handlers and wake-up fd,
and the watch that the module-level `check`, `at` and `wait` see), and `__exit__` puts back what
was there. The library calls those three at its safe points; outside an entered watch they do
nothing but wait, so an in-process caller keeps its own Ctrl-C handling.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Callable, Optional

EXIT_CODE = 130  # the shell's code for a process ended by SIGINT
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(Exception):
  """Raised at a safe point after SIGINT / SIGTERM; `stage` is what had just finished."""

  def __init__(self, signum: int, stage: str):
    super().__init__(f"{signal.Signals(signum).name} received; stopped after {stage}")
    self.signum = signum
    self.stage = stage


class Watch:
  """Records SIGINT / SIGTERM while active; `check()` raises `Interrupted` once one came.

  An inactive watch (outside its `with` block, or entered off the main thread, where Python
  cannot install handlers) never raises: an in-process caller keeps its own Ctrl-C handling.

  Args:
    exit_on_second: a second signal ends the process at once (os._exit(130)).
  """

  def __init__(self, exit_on_second: bool = False):
    self.exit_on_second = exit_on_second
    self.stage = "starting"  # what the run is doing now, for the notice
    self.quit_hint: Callable[[], str] = lambda: ""  # how to go on, said when a second signal quits
    self._signum: Optional[int] = None
    self._count = 0
    self._previous: dict = {}
    self._old_fd: Optional[int] = None
    self._pipe: Optional[tuple] = None
    self._lock = threading.Lock()

  @property
  def requested(self) -> bool:
    return self._signum is not None

  def at(self, stage: str) -> None:
    """Names what the run does next (it shows in the notice); checks first."""
    self.check()
    self.stage = stage

  def check(self) -> None:
    """A safe point: raises `Interrupted` if a signal came."""
    if self._signum is not None:
      raise Interrupted(self._signum, self.stage)

  def wait(self, future, poll_s: float = 0.2) -> None:
    """Waits for a concurrent.futures.Future, checking for a signal meanwhile."""
    import concurrent.futures

    while not future.done():
      self.check()
      concurrent.futures.wait([future], timeout=poll_s)
    self.check()

  # The handler and the fd reader both land here; each signal is counted once, by the reader when
  # the wake-up fd is ours (it sees the signal even while the main thread is inside XLA), else here.
  def _record(self, signum: int, count: bool) -> None:
    with self._lock:
      first = self._signum is None
      if first:
        self._signum = signum
      if count:
        self._count += 1
      n = self._count
    if count and n == 1:
      again = "; Ctrl-C again to quit at once" if self.exit_on_second else ""
      _say(
        f"\n{signal.Signals(signum).name}: stopping once {self.stage} finishes (committed checkpoints are kept{again})"
      )
    elif count and n >= 2 and self.exit_on_second:
      hint = self.quit_hint()
      _say(
        f"{signal.Signals(signum).name} again: quitting now; the committed checkpoints are intact"
        + (f"; {hint}" if hint else "")
      )
      os._exit(EXIT_CODE)

  def _handler(self, signum, frame) -> None:
    self._record(signum, count=self._pipe is None)

  def _read(self, fd: int) -> None:
    try:
      while True:
        data = os.read(fd, 64)
        if not data:  # the write end closed: the watch ended
          return
        for b in data:
          if b in (int(s) for s in SIGNALS):
            self._record(b, count=True)
    except OSError:
      pass
    finally:
      os.close(fd)

  def __enter__(self) -> "Watch":
    if threading.current_thread() is not threading.main_thread():
      return self
    _ACTIVE.append(self)
    self._previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    for sig in SIGNALS:
      signal.signal(sig, self._handler)
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
      self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
      self._pipe = (r, w)
      threading.Thread(target=self._read, args=(r,), name="interrupt-notice", daemon=True).start()
    except (ValueError, OSError):
      os.close(r)
      os.close(w)
    return self

  def __exit__(self, *exc) -> None:
    if not self._previous:
      return
    if self in _ACTIVE:
      _ACTIVE.remove(self)
    if self._pipe is not None:
      signal.set_wakeup_fd(self._old_fd if self._old_fd is not None else -1)
      os.close(self._pipe[1])  # the reader sees end-of-file and returns
      self._pipe = None
    for sig, handler in self._previous.items():
      signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
    self._previous = {}


_ACTIVE: list = []  # the entered watches, innermost last (only the main thread enters one)


def _current() -> Optional[Watch]:
  return _ACTIVE[-1] if _ACTIVE else None


def check() -> None:
  """A safe point: raises `Interrupted` if a signal came while a watch is entered."""
  watch = _current()
  if watch is not None:
    watch.check()


def at(stage: str) -> None:
  """A safe point, then names what the run does next (the notice says what is being finished)."""
  watch = _current()
  if watch is not None:
    watch.at(stage)


def doing(stage: str) -> None:
  """Names what the run does next without a safe point (a checkpoint write is finished first)."""
  watch = _current()
  if watch is not None:
    watch.stage = stage


def wait(future) -> None:
  """Waits for a concurrent.futures.Future, checking for a signal meanwhile."""
  watch = _current()
  if watch is not None:
    watch.wait(future)
  else:
    future.result()


def caused_by_interrupt(e: BaseException) -> bool:
  """Whether `e` comes from Ctrl-C (a KeyboardInterrupt or Interrupted in its chain of causes),
  re-raised by a library as its own error."""
  seen = set()
  while e is not None and id(e) not in seen:
    if isinstance(e, (KeyboardInterrupt, Interrupted)):
      return True
    seen.add(id(e))
    e = e.__cause__ or e.__context__
  return False


def exit_at_once() -> bool:
  """Whether a process that stops now should end at once (os._exit) rather than wind down: a
  background compile that nothing will use would hold the interpreter's exit (and its teardown
  crashes under a compiling thread), and with several processes JAX's shutdown barrier would wait
  for the others, which stop at their next collective instead."""
  compiling = any(t.name.startswith("compile-ahead") and t.is_alive() for t in threading.enumerate())
  return compiling or ("jax" in sys.modules and sys.modules["jax"].distributed.is_initialized())


def _say(text: str) -> None:  # the immediate notice of a signal
  print(text, file=sys.stderr, flush=True)
