"""Changing a config by dotted field names: `replace(config, **{"planner.horizon": 5})` and the
`FIELD=VALUE` strings of `--set` / `--vary` (`parse_overrides`)."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from mbrl_jax.configs._validate import ConfigError
from mbrl_jax.configs._validate import check as _check
from mbrl_jax.configs.schemas import with_planner


def parse_overrides(items) -> dict:
  """["planner.horizon=5", "dynamics.predict_dtype=bfloat16"] -> {"planner.horizon": 5, ...}.

  Values are JSON (5, 0.1, true, [64,64], null); a bare word that is not JSON is a string, so
  `dynamics.predict_dtype=bfloat16` needs no quotes. Types are checked when the config is built.
  """
  out = {}
  for item in items:
    field, sep, value = item.partition("=")
    _check(bool(sep and field), "override", "must be FIELD=VALUE, e.g. planner.horizon=5", item)
    try:
      out[field] = json.loads(value)
    except json.JSONDecodeError:
      _check(value.isidentifier(), field, "must be JSON (5, 0.1, true, [64,64]) or a bare word", value)
      out[field] = value
  return out


def parse_value(text: str) -> Any:
  """An option's text as a value, for the config to check: JSON (5, 0.1, true, null), a
  comma-separated list of them (500,500), else the text itself (bfloat16)."""
  try:
    return json.loads(text)
  except json.JSONDecodeError:
    pass
  if "," in text:
    return [parse_value(t) for t in text.split(",")]
  for number in (int, float):  # what JSON refuses but Python reads: .5, +1, 1_000, nan (refused later)
    try:
      return number(text)
    except ValueError:
      pass
  return text


def flat(config) -> dict:
  """{dotted field: value} of a config, as `replace`, `--set` and `--vary` name its fields."""
  out = {}
  for group, sub in config.to_dict().items():
    out.update({f"{group}.{k}": v for k, v in sub.items()} if isinstance(sub, dict) else {group: sub})
  return out


def build(klass, fields: Any, group: str):
  """klass(**fields) with unknown or mistyped fields as ConfigErrors naming them."""
  _check(isinstance(fields, dict), group, "must be a JSON object of fields", fields)
  names = {f.name for f in dataclasses.fields(klass)}
  for name in fields:
    _check(name in names, f"{group}.{name}", f"is not a field of {group} ({', '.join(sorted(names))})", fields[name])
  try:
    return klass(**fields)
  except TypeError as e:
    raise ConfigError(group, str(e)) from None


def replace(config, **overrides: Any):
  """Returns a copy with dotted overrides, e.g. replace(c, **{"planner.horizon": 5, "seed": 1}).

  `planner="cem"` (a planner name) switches the planner type first (`with_planner`); unknown groups
  or fields are ConfigErrors naming them (`.field`).
  """
  groups: dict = {}
  top: dict = {}
  if isinstance(overrides.get("planner"), str):
    config = with_planner(config, overrides.pop("planner"))
  names = {f.name: f for f in dataclasses.fields(config)}
  for key, value in overrides.items():
    group, dot, field = key.partition(".")
    _check(group in names, key, f"is not a config field (fields: {', '.join(sorted(names))})", value)
    if dot:
      _check(dataclasses.is_dataclass(getattr(config, group)), key, f"{group} has no sub-fields", value)
      groups.setdefault(group, {})[field] = value
    else:
      _check(
        not dataclasses.is_dataclass(getattr(config, group)),
        key,
        f"is a group of fields; set {group}.FIELD=VALUE",
        value,
      )
      top[key] = value
  for group, fields in groups.items():
    sub = getattr(config, group)
    top[group] = build(type(sub), {**{f.name: getattr(sub, f.name) for f in dataclasses.fields(sub)}, **fields}, group)
  try:
    return dataclasses.replace(config, **top)
  except TypeError as e:
    raise ConfigError("config", str(e)) from None
