import pytest

from mbrl_jax import configs


def test_presets_are_valid_and_distinct():
  cpu, paper = configs.get_preset("cpu"), configs.get_preset("paper")
  assert paper.planner.horizon == 15 and paper.planner.num_candidates == 1000
  assert paper.env.episode_length == 1000 and paper.iterations == 15
  assert paper.dynamics.learning_rate == 1e-3
  assert cpu != paper


def test_unknown_preset_names_the_field():
  with pytest.raises(ValueError, match="preset"):
    configs.get_preset("laptop")


@pytest.mark.parametrize("overrides, field", [
    ({"planner.horizon": 0}, "horizon"),
    ({"planner.num_candidates": -5}, "num_candidates"),
    ({"env.episode_length": 0}, "episode_length"),
    ({"env.name": "ant"}, "env.name"),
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
    ({"env.small_linalg": "yes"}, "small_linalg"),
])
def test_invalid_values_raise_naming_the_field(overrides, field):
  with pytest.raises(ValueError, match=field):
    configs.replace(configs.CPU, **overrides)


def test_eval_horizon_must_fit_in_episode():
  with pytest.raises(ValueError, match="eval_horizons"):
    configs.replace(configs.CPU, **{"env.episode_length": 10})


def test_json_round_trip_restores_equal_config():
  cfg = configs.replace(configs.PAPER, **{"planner.horizon": 7, "data.aggregate": False,
                                         "dynamics.hidden_sizes": (32, 16), "data.rl_fraction": 0.9})
  back = configs.MBRLConfig.from_json(cfg.to_json())
  assert back == cfg
  assert isinstance(back.dynamics.hidden_sizes, tuple)
  assert hash(back) == hash(cfg)  # usable as a static jit argument / cache key


def test_configs_are_frozen():
  with pytest.raises(Exception):
    configs.CPU.iterations = 3


def test_config_json_from_before_the_solver_cap_keeps_brax_solver():
  d = configs.CPU.to_dict()
  del d["env"]["ls_iterations"], d["env"]["solver_iterations"]
  assert configs.MBRLConfig.from_dict(d).env.ls_iterations is None


def test_parse_overrides_reads_json_values_and_names_bad_items():
  assert configs.parse_overrides(["planner.horizon=5", "dynamics.hidden_sizes=[8,8]"]) == {
      "planner.horizon": 5, "dynamics.hidden_sizes": [8, 8]}
  with pytest.raises(ValueError, match="FIELD=VALUE"):
    configs.parse_overrides(["horizon"])
  assert configs.parse_overrides(["dynamics.predict_dtype=bfloat16"]) == {"dynamics.predict_dtype": "bfloat16"}
  with pytest.raises(ValueError, match="planner.horizon"):
    configs.parse_overrides(["planner.horizon=[5"])
  with pytest.raises(ValueError, match="horizon"):  # a word where a number belongs: the config says so
    configs.replace(configs.CPU, **configs.parse_overrides(["planner.horizon=x"]))
