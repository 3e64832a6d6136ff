import subprocess
import sys

import numpy as np
import pytest

from mbrl_jax import configs, envs


def test_presets_are_valid_and_distinct():
  cpu, paper = configs.get_preset("cpu"), configs.get_preset("paper")
  assert paper.planner.horizon == 15 and paper.planner.num_candidates == 1000
  assert paper.env.episode_length == 1000 and paper.iterations == 15
  assert paper.dynamics.learning_rate == 1e-3
  assert cpu != paper


def test_unknown_preset_names_the_field():
  with pytest.raises(ValueError, match="preset"):
    configs.get_preset("laptop")


@pytest.mark.parametrize(
  "overrides, field",
  [
    ({"planner.horizon": 0}, "horizon"),
    ({"planner.num_candidates": -5}, "num_candidates"),
    ({"env.episode_length": 0}, "episode_length"),
    ({"env.name": ""}, "env.name"),
    ({"dynamics.hidden_sizes": ()}, "hidden_sizes"),
    ({"dynamics.learning_rate": 0.0}, "learning_rate"),
    ({"dynamics.val_fraction": 0.9}, "val_fraction"),
    ({"data.rl_fraction": 1.5}, "rl_fraction"),
    ({"iterations": 0}, "iterations"),
    ({"seed": -1}, "seed"),
    ({"planner.num_candidates": 2.5}, "num_candidates"),
    ({"planner.unroll": 0}, "unroll"),
    ({"env.ls_iterations": 0}, "ls_iterations"),
    ({"env.solver_iterations": 1.5}, "solver_iterations"),
    ({"env.solver_tolerance": 0.0}, "solver_tolerance"),
  ],
)
def test_invalid_values_raise_naming_the_field(overrides, field):
  with pytest.raises(ValueError, match=field):
    configs.replace(configs.CPU, **overrides)


def test_configs_is_a_leaf_and_the_registry_checks_env_names():
  # configs imports nothing of the package: a name is checked where the registry is looked up.
  import ast
  from pathlib import Path

  for path in Path(configs.__file__).parent.glob("*.py"):
    for node in ast.walk(ast.parse(path.read_text())):
      names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
      names += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
      assert not [n for n in names if n.startswith("mbrl_jax") and not n.startswith("mbrl_jax.configs")], path
  # ... and importing it loads no body (the package's own names load on first use).
  probe = "import sys, mbrl_jax.configs; print(sorted(m for m in sys.modules if m.startswith('mbrl_jax.')))"
  loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
  assert "mbrl_jax.configs" in loaded and "mbrl_jax.envs" not in loaded and "mbrl_jax.api" not in loaded, loaded
  config = configs.replace(configs.CPU, **{"env.name": "humanoid"})
  with pytest.raises(configs.ConfigError, match="env.name: unknown environment") as e:
    envs.get_spec(config.env.name)
  assert e.value.field == "env.name"


def test_packed_fields_are_marked_on_the_field_and_make_run_params():
  from mbrl_jax import mbrl

  assert configs.PACKED_FIELDS == {
    "dynamics.predict_delta": True,
    "dynamics.learning_rate": 1e-3,
    "data.aggregate": True,
    "data.rl_fraction": None,
    "seed": 0,
  }
  assert mbrl.RunParams._fields == ("predict_delta", "learning_rate", "aggregate", "rl_fraction")
  params = mbrl.run_params(configs.replace(configs.CPU, **{"data.rl_fraction": 0.5, "data.aggregate": False}))
  assert params.rl_fraction.dtype == "float32" and float(params.rl_fraction) == 0.5 and not params.aggregate
  assert np.isnan(mbrl.run_params(configs.CPU).rl_fraction)


def test_eval_horizon_must_fit_in_episode():
  with pytest.raises(ValueError, match="eval_horizons"):
    configs.replace(configs.CPU, **{"env.episode_length": 10})


def test_json_round_trip_restores_equal_config():
  cfg = configs.replace(
    configs.PAPER,
    **{"planner.horizon": 7, "data.aggregate": False, "dynamics.hidden_sizes": (32, 16), "data.rl_fraction": 0.9},
  )
  back = configs.MBRLConfig.from_json(cfg.to_json())
  assert back == cfg
  assert isinstance(back.dynamics.hidden_sizes, tuple)
  assert hash(back) == hash(cfg)  # usable as a static jit argument / cache key


def test_configs_are_frozen():
  with pytest.raises(Exception):
    configs.CPU.iterations = 3


def test_a_config_json_of_an_earlier_release_is_refused_naming_the_field():
  d = configs.CPU.to_dict()
  d["env"]["backend"] = "mjx"  # a field that 0.x releases before this one wrote
  with pytest.raises(configs.ConfigError) as e:
    configs.MBRLConfig.from_dict(d)
  assert e.value.field == "env.backend"
  d = configs.CPU.to_dict()
  del d["planner"]["type"]
  with pytest.raises(configs.ConfigError, match="planner.type"):
    configs.MBRLConfig.from_dict(d)
  assert configs.MBRLConfig.from_dict(configs.PETS.to_dict()) == configs.PETS


def test_config_errors_carry_the_dotted_field_of_every_group():
  cases = {
    "planner.horizon": 0,
    "env.episode_length": 0,
    "dynamics.epochs": 0,
    "data.random_episodes": 0,
    "iterations": 0,
    "seed": -1,
    "env.name": "",
  }
  for field, value in cases.items():
    with pytest.raises(configs.ConfigError) as e:
      configs.replace(configs.CPU, **{field: value})
    assert e.value.field == field, (field, e.value)
  with pytest.raises(configs.ConfigError) as e:
    configs.replace(configs.MBMF_PRESETS["cpu"], **{"ppo.num_envs": 0})
  assert e.value.field == "ppo.num_envs"
  with pytest.raises(configs.ConfigError) as e:
    configs.MBMFConfig.from_dict({"ppo": {"num_envs": 4}, "bogus": 1})
  assert e.value.field == "bogus"


def test_parse_overrides_reads_json_values_and_names_bad_items():
  assert configs.parse_overrides(["planner.horizon=5", "dynamics.hidden_sizes=[8,8]"]) == {
    "planner.horizon": 5,
    "dynamics.hidden_sizes": [8, 8],
  }
  with pytest.raises(ValueError, match="FIELD=VALUE"):
    configs.parse_overrides(["horizon"])
  assert configs.parse_overrides(["dynamics.predict_dtype=bfloat16"]) == {"dynamics.predict_dtype": "bfloat16"}
  with pytest.raises(ValueError, match="planner.horizon"):
    configs.parse_overrides(["planner.horizon=[5"])
  with pytest.raises(ValueError, match="horizon"):  # a word where a number belongs: the config says so
    configs.replace(configs.CPU, **configs.parse_overrides(["planner.horizon=x"]))


def _field(config, dotted):
  if dotted == "planner":
    return configs.planner_name(config.planner)
  for part in dotted.split("."):
    config = getattr(config, part)
  return config


def test_env_overrides_apply_to_every_preset_and_yield_to_the_users_options():
  from mbrl_jax import cli

  assert configs.ENV_OVERRIDES, "the table has rows"
  for env, row in configs.ENV_OVERRIDES.items():
    assert env in envs.names()
    for name in configs.PRESETS:
      config = configs.get_preset(name, env)
      assert config.env.name == env
      assert all(_field(config, f) == v for f, v in row.items()), (env, name)
  assert "halfcheetah" not in configs.ENV_OVERRIDES  # the presets are HalfCheetah's as they stand
  assert configs.get_preset("cpu", "halfcheetah") == configs.replace(configs.CPU, **{"env.name": "halfcheetah"})
  parse = lambda argv: cli.resolve_config(cli.build_parser().parse_args(argv))
  env, row = next(iter(configs.ENV_OVERRIDES.items()))
  assert parse(["run", env]) == configs.get_preset("cpu", env)
  assert parse(["run", env, "--horizon", "7"]).planner.horizon == 7  # the user's option wins
  for table in (configs.ENV_OVERRIDES, configs.ENV_PRESET_OVERRIDES, configs.MBPO_ENV_OVERRIDES):
    with pytest.raises(TypeError):  # read-only: no process-wide state for one caller to change
      table["swimmer"] = {"planner.horizon": 12}


def test_env_preset_overrides_apply_to_their_preset_only():
  from mbrl_jax import cli

  parse = lambda argv: cli.resolve_config(cli.build_parser().parse_args(argv))
  assert configs.ENV_PRESET_OVERRIDES, "the table has rows"
  for (env, preset), row in configs.ENV_PRESET_OVERRIDES.items():
    assert env in envs.names() and preset in configs.PRESETS
    config = configs.get_preset(preset, env)
    assert all(_field(config, f) == v for f, v in {**configs.ENV_OVERRIDES.get(env, {}), **row}.items())
    for other in set(configs.PRESETS) - {p for e, p in configs.ENV_PRESET_OVERRIDES if e == env}:
      assert configs.get_preset(other, env) == configs.replace(
        configs.PRESETS[other], **{"env.name": env, **configs.ENV_OVERRIDES.get(env, {})}
      )
  cpu = parse(["run", "inverted_pendulum"])
  assert configs.planner_name(cpu.planner) == "cem" and cpu.planner.num_candidates == 100
  assert parse(["run", "inverted_pendulum", "--candidates", "40"]).planner.num_candidates == 40  # the user wins
  assert configs.planner_name(parse(["run", "inverted_pendulum", "--planner", "rs"]).planner) == "rs"


@pytest.mark.parametrize("propagation", ["ts_inf", "ts1", "expectation"])
def test_the_particle_split_rule_holds_on_every_path(propagation):
  """5 planning members, 3 particles: refused alike by the config, the CLI (naming the option typed)
  and plan() under both trajectory-sampling modes; accepted alike under expectation."""
  import jax.numpy as jnp

  from mbrl_jax import cli, planning

  fields = {"dynamics.kind": "pe", "dynamics.ensemble_size": 5, "dynamics.num_elites": 5}
  fields |= {"dynamics.propagation": propagation, "planner.num_particles": 3}
  argv = ["run", "halfcheetah", "--model", "pe", "--ensemble-size", "5", "--set", "dynamics.num_elites=5"]
  argv += ["--propagation", propagation, "--particles", "3"]

  dynamics = lambda params, obs, action, key: obs
  if propagation != "expectation":
    dynamics.members = 5  # what models.propagation gives a trajectory-sampling planner
  evaluate = lambda: planning.evaluate_sequences(
    dynamics, lambda o, a, n: jnp.zeros(o.shape[0]), None, jnp.zeros(2), jnp.zeros((4, 2, 1)), num_particles=3
  )
  if propagation == "expectation":
    assert configs.replace(configs.CPU, **fields).planner.num_particles == 3
    assert cli.resolve_config(cli.build_parser().parse_args(argv)).planner.num_particles == 3
    assert evaluate().shape == (4,)
    return
  with pytest.raises(configs.ConfigError) as e:
    configs.replace(configs.CPU, **fields)
  assert e.value.field == "planner.num_particles"
  with pytest.raises(cli.UsageError, match="--particles"):
    cli.resolve_config(cli.build_parser().parse_args(argv))
  with pytest.raises(ValueError, match="num_particles"):
    evaluate()
