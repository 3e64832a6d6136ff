"""Validation helpers shared by the config schemas: every rule raises `ConfigError` naming its field.

A field is named by its dotted path in `MBRLConfig` / `MBMFConfig` ("planner.horizon", "seed"), the
same path `replace`, `--set` and the sweep's `--vary` take, so a caller maps an error to what the
user typed by `ConfigError.field`, never by parsing the message.
"""

from __future__ import annotations

import math
from typing import Any, Optional

_MISSING = object()


class ConfigError(ValueError):
  """A config value breaks a rule. `field` is its dotted path, `message` the rule."""

  def __init__(self, field: str, message: str, value: Any = _MISSING):
    self.field, self.message, self.value = field, message, value
    super().__init__(f"{field}: {message}{self.got}")

  @property
  def got(self) -> str:
    """' (got VALUE)', or '' where the error has no value."""
    return "" if self.value is _MISSING else f" (got {self.value!r})"

  def within(self, group: str) -> "ConfigError":
    """The same error with its field under `group` (a bare field of a sub-config)."""
    return ConfigError(f"{group}.{self.field}", self.message, self.value)


def as_tuple(value: Any) -> Any:
  """A list or tuple field's value as a tuple: a bare number is its one entry (--hidden 500), and
  anything else stays as it is for the field's check to refuse."""
  if isinstance(value, (list, tuple)):
    return tuple(value)
  return (value,) if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def check_seeds(seeds) -> tuple:
  """`seeds` as a tuple of distinct integers >= 0 (ConfigError 'seeds' otherwise)."""
  try:
    seeds = tuple(int(s) for s in seeds)
  except (TypeError, ValueError):
    raise ConfigError("seeds", "must be distinct integers >= 0", seeds) from None
  check(
    bool(seeds) and len(set(seeds)) == len(seeds) and min(seeds) >= 0,
    "seeds",
    "must be distinct integers >= 0",
    list(seeds),
  )
  return seeds


def check(cond: bool, field: str, msg: str, value: Any = _MISSING) -> None:
  if not cond:
    raise ConfigError(field, msg, value)


def check_int(obj: Any, field: str, low: int, high: Optional[int] = None) -> None:
  value = getattr(obj, field)
  ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
  if high is not None:
    ok = ok and value <= high
  rng = f">= {low}" if high is None else f"in [{low}, {high}]"
  check(ok, field, f"must be an integer {rng}", value)


def check_float(obj: Any, field: str, low: float, high: float, low_open: bool = False) -> None:
  value = getattr(obj, field)
  ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
  ok = ok and (value > low if low_open else value >= low) and value <= high
  bracket = "(" if low_open else "["
  check(ok, field, f"must be a number in {bracket}{low}, {high}]", value)


def check_bool(obj: Any, field: str) -> None:
  check(isinstance(getattr(obj, field), bool), field, "must be true or false", getattr(obj, field))


def group(name: str):
  """Class decorator: the sub-config's errors name their fields under `name` ("horizon" ->
  "planner.horizon"), whichever class of the group raised them."""

  def wrap(cls):
    post = cls.__dict__.get("__post_init__")
    if post is None:
      return cls

    def __post_init__(self):
      try:
        post(self)
      except ConfigError as e:
        if e.field.startswith(name + "."):
          raise
        raise e.within(name) from None

    cls.__post_init__ = __post_init__
    return cls

  return wrap
