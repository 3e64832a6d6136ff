"""An agent in Gymnasium's own task of its body: the tasks' sizes match the bodies', the episode loop
maps actions onto Gymnasium's box and stops at its time limit, and a body without a task is refused."""

import json

import gymnasium
import numpy as np
import pytest

from mbrl_jax import configs, gymnasium_eval


@pytest.mark.parametrize("body", sorted(gymnasium_eval.TASKS))
def test_each_task_has_the_body_s_sizes(body):
  task = gymnasium_eval.make_task(configs.EnvConfig(name=body, episode_length=20))
  assert task.spec.max_episode_steps == 20
  task.close()


def test_the_episode_loop_maps_actions_and_stops_at_the_time_limit(tmp_path, monkeypatch):
  """A fake agent of the inverted pendulum ([-1, 1] here, [-3, 3] in Gymnasium) that always pushes
  +0.5: Gymnasium sees +1.5, and the returns equal Gymnasium's own episodes of that action."""
  env = configs.EnvConfig(name="inverted_pendulum", episode_length=30)
  (tmp_path / "config.json").write_text(json.dumps({"env": env.__dict__}))
  agent = gymnasium_eval.Agent(env, "fake", lambda obs, key, carry: (np.array([0.5], np.float32), carry + 1), 0)
  monkeypatch.setattr(gymnasium_eval, "load_agent", lambda *a, **k: agent)
  got = gymnasium_eval.evaluate(tmp_path, episodes=2, seed=5)
  expected = []
  for seed in (5, 6):
    task = gymnasium.make("InvertedPendulum-v5", max_episode_steps=30)
    task.reset(seed=seed)
    total, done = 0.0, False
    while not done:
      _, r, term, trunc, _ = task.step(np.array([1.5]))
      total, done = total + r, term or trunc
    expected.append(total)
  assert got["task"] == "InvertedPendulum-v5" and got["returns"] == expected
  assert all(1 <= n <= 30 for n in got["lengths"])


def test_a_body_without_a_gymnasium_task_is_refused_before_loading(tmp_path):
  (tmp_path / "config.json").write_text(json.dumps({"env": {"name": "sled"}}))
  with pytest.raises(configs.ConfigError) as e:
    gymnasium_eval.evaluate(tmp_path, episodes=1)
  assert e.value.field == "env.name" and "no Gymnasium task" in str(e.value)
