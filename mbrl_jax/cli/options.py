"""The parser, built from the library's table of commands and options (`configs.options`), and the
one line a ConfigError becomes: the option the user typed for the error's field."""

from __future__ import annotations

import argparse
from typing import Sequence

from mbrl_jax import configs
from mbrl_jax.configs.options import COMMANDS, RUN_OPTIONS, Option, blame, read

EXIT_USAGE = 2


class UsageError(Exception):
  pass


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # one line, not argparse's usage block
    raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
  """Every command's arguments, from `configs.options.COMMANDS`. Numbers are read here; their ranges
  are the library's to check."""
  from mbrl_jax import envs, sweep

  names = {"envs": ", ".join(envs.names()), "studies": ", ".join(sweep.STUDIES)}
  parser = _Parser(prog="python -m mbrl_jax", description="model-based RL on batched MJX bodies")
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  for command, (text, arguments) in COMMANDS.items():
    p = sub.add_parser(command, help=text)
    for a in arguments:
      if isinstance(a, Option) and a.const is not None:
        p.add_argument(a.flag, dest=a.dest, action="store_const", const=a.const, help=a.help)
      elif isinstance(a, Option):
        p.add_argument(a.flag, dest=a.dest, choices=a.choices and list(a.choices), help=a.help)
      else:
        p.add_argument(*a.names, **{**a.kw, **({"help": a.kw["help"].format(**names)} if "help" in a.kw else {})})
  return parser


def typed(args, options: Sequence[Option]) -> tuple:
  """({field: value} that the options and --set give, {field: the option that gave it})."""
  return read(vars(args), options, args.set)


def resolve_config(args, cmd=None) -> configs.MBRLConfig:
  """A run's config: its env's preset, the options and --set, and the module that registered the env."""
  from mbrl_jax import envs

  base, given = f"--preset {args.preset}", {}
  try:
    fields, given = typed(args, RUN_OPTIONS)
    if cmd is not None:
      cmd.given, cmd.base = given, base
    return configs.replace(configs.get_preset(args.preset, args.env), **{**envs.module_fields(args.env, args.env_module), **fields})  # fmt: skip
  except configs.ConfigError as e:
    raise UsageError(blame(e, given, base)) from None
