"""An MB-MF directory (RUN/mbmf, or wherever `mbmf --out` put it): its config.json, the record of
its expert (expert.json, `expert.Expert.record`), one Orbax checkpoint per stage (distill, ppo,
mf), and labels/roundK.npz, the data that distillation's round K fitted (`save_labels`; a later
distillation starts from it through `distill.labels_from`), with labels/relabelled.npz from
relabelling's first chunk until the distillation commits (`save_relabelled`: an interrupted
distillation goes on from its relabelled chunks). `prepare` checks a directory against
the config and expert that a call brings before anything is written; `stage` reuses a committed
stage or saves a new one; `load_policy` reads one for render and evaluate. `mbmf.run_stages` runs
the stages.
"""

from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path
from typing import Optional

import jax
import numpy as np

from mbrl_jax import configs, envs, rundir
from mbrl_jax import distill as distill_lib
from mbrl_jax.configs import MBMF_STAGES as STAGES
from mbrl_jax.configs import MBMFConfig, MBRLConfig
from mbrl_jax.expert import Expert, RecordedExpert

logger = logging.getLogger(__name__)


def output_of(run_dir: Path, out: Optional[Path]) -> Path:
  """Where `mbmf RUN` writes: `out`, else RUN/mbmf; an MB-MF directory given as RUN goes on in place
  (ConfigError 'out' for another). ConfigError 'run_dir' for a directory that is neither."""
  run_dir = Path(run_dir)
  recorded = rundir.is_mbmf_dir(run_dir)
  if not (run_dir / "config.json").is_file() or not (recorded or (run_dir / "checkpoints").is_dir()):
    raise configs.ConfigError(
      "run_dir", f"{run_dir} is not a run directory (needs config.json and checkpoints/) nor an MB-MF one"
    )
  if recorded:
    return in_place_out(run_dir, out)
  return Path(out) if out is not None else run_dir / "mbmf"


def owned(run_dir: Path, out: Path) -> list:
  """The directories whose lock `mbmf RUN` holds while it runs: RUN; OUT where it lies elsewhere;
  and RUN's MB run where RUN is its RUN/mbmf, so that `mbmf RUN/mbmf` never runs beside `mbmf RUN`."""
  run_dir, out = Path(run_dir), Path(out)
  owners = [run_dir.parent] if rundir.is_mbmf_dir(run_dir) and (run_dir.parent / "checkpoints").is_dir() else []
  owners.append(run_dir)
  return owners + ([] if out.resolve().is_relative_to(run_dir.resolve()) else [out])


def abstract_params(env_config, config: MBMFConfig):
  """The PolicyParams structure (shapes only) a stage's checkpoint holds."""
  spec = envs.get_spec(env_config.name, env_config.module)  # the sizes, without building the env
  obs_dim = spec.observation_size
  networks = distill_lib.make_networks(config.distill, obs_dim, spec.action_size)
  return jax.eval_shape(lambda k: distill_lib.init_params(networks, obs_dim, k), jax.random.PRNGKey(0))


def expert_env_config(mbmf_dir: Path):
  """The env config of the expert that an MB-MF directory records (its expert.json), or of RUN's
  config for the oldest directories, RUN/mbmf without a record."""
  mbmf_dir = Path(mbmf_dir)
  if (mbmf_dir / rundir.EXPERT_RECORD).is_file():  # wherever --out put it
    return MBRLConfig.from_dict(json.loads((mbmf_dir / rundir.EXPERT_RECORD).read_text())["run"]).env
  return MBRLConfig.from_json((mbmf_dir.parent / "config.json").read_text()).env


def load_policy(mbmf_dir: Path, stage: str):
  """(MBMFConfig, PolicyParams) of a finished stage in an MB-MF directory (RUN/mbmf or another `--out`)."""
  from mbrl_jax.checkpoint import Checkpointer

  mbmf_dir = Path(mbmf_dir)
  if stage not in STAGES:
    raise configs.ConfigError("policy", f"must be one of {STAGES}", stage)
  if not (mbmf_dir / "config.json").is_file() or not (mbmf_dir / stage).is_dir():
    raise configs.ConfigError(
      "policy", f"{mbmf_dir} holds no finished {stage} stage (run `python -m mbrl_jax mbmf` first)"
    )
  config = MBMFConfig.from_dict(json.loads((mbmf_dir / "config.json").read_text()))
  ckpt = Checkpointer(mbmf_dir / stage)
  try:
    step = ckpt.latest_step()
    if step is None:
      raise configs.ConfigError("policy", f"{mbmf_dir / stage} holds no checkpoint")
    params, _ = ckpt.restore(step, abstract_params(expert_env_config(mbmf_dir), config))
  finally:
    ckpt.close()
  return config, params


LABELS = "labels"  # OUT/labels/roundK.npz: the data that distillation's round K fitted


def labels_path(out: Path, round_: int) -> Path:
  return Path(out) / LABELS / f"round{round_}.npz"


RELABELLED = "relabelled.npz"  # OUT/labels/relabelled.npz: relabelling's finished chunks so far


def relabelled_path(out: Path) -> Path:
  return Path(out) / LABELS / RELABELLED


def _save_npz(path: Path, meta: dict, **arrays) -> None:
  """`arrays` and `meta` (as JSON) to the .npz `path`, whole: a reader never sees half a file."""
  path.parent.mkdir(parents=True, exist_ok=True)

  def write(tmp: Path) -> None:
    with open(tmp, "wb") as f:  # a file object: np.savez would add ".npz" to a path
      np.savez(f, meta=np.array(json.dumps(meta, sort_keys=True)), **{k: np.asarray(v) for k, v in arrays.items()})

  rundir.replace_with(path, write)


def save_relabelled(out: Path, labels, meta: dict) -> None:
  """Writes the labels [N, A] of relabelling's first N states with `meta` (what they were planned
  for: `relabel` compares it before it goes on from them)."""
  _save_npz(relabelled_path(out), meta, labels=labels)


def load_relabelled(out: Path, meta: dict) -> Optional[np.ndarray]:
  """The labels that `save_relabelled` kept in `out` for these `meta` (the same states, key,
  planner and expert), or None where there are none, they are unreadable, or they were planned
  for something else (relabelling then starts afresh, and the file is replaced)."""
  path = relabelled_path(out)
  if not path.is_file():
    return None
  try:
    with np.load(path) as f:
      saved, labels = json.loads(str(f["meta"])), f["labels"]
  except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as e:
    logger.info(f"[distill] {path} is unreadable ({e!r}); relabelling starts afresh")
    return None
  if saved != json.loads(json.dumps(meta, sort_keys=True)):
    logger.info(f"[distill] {path} was planned for other states or another planner; relabelling starts afresh")
    return None
  return labels


def save_labels(out: Path, round_: int, obs, actions, is_val, meta: dict) -> Path:
  """Writes round `round_`'s distillation data, obs [M, O], actions [M, A] and is_val [M] (the
  held-out split), and `meta` (JSON: who labelled them, the real steps their DAgger rounds took)
  to OUT/labels/roundK.npz, whole; returns its path.

  The files of earlier rounds go (this round's data holds theirs). A later round's file, left by an
  interrupted call of the same config in the same OUT (`prepare`), stays until this call reaches
  that round, so relabelling done before an interruption is not lost to the next call."""
  path = labels_path(out, round_)
  _save_npz(path, meta, obs=obs, actions=actions, is_val=is_val)
  for old in path.parent.glob("round*.npz"):
    k = old.stem.removeprefix("round")
    if k.isdigit() and int(k) < round_:
      old.unlink()
  return path


def expert_identity(expert: Expert) -> dict:
  """What labels record of the expert that labelled them (`Expert.record`'s who and its MB returns)."""
  record = expert.record(expert.index)
  return {k: record[k] for k in ("run_index", "iteration", "returns")}


def load_labels(path, expert: Expert) -> tuple:
  """(obs [M, O], actions [M, A], is_val [M], meta) that `save_labels` wrote, for `expert`.

  ConfigError('distill.labels_from') where the file is missing or unreadable, holds another body's
  data, or was labelled for another expert: the real steps behind its states would not be this
  expert's (`distill` counts the file's DAgger and selection steps on top of this expert's)."""
  field = "distill.labels_from"
  try:
    with np.load(Path(path)) as f:
      obs, actions, is_val = f["obs"], f["actions"], f["is_val"].astype(bool)
      meta = json.loads(str(f["meta"]))
    # select_steps is absent from the files written before distill.fits
    for name, steps in (("dagger_steps", meta["dagger_steps"]), ("select_steps", meta.get("select_steps", 0))):
      if not isinstance(steps, int) or steps < 0:
        raise ValueError(f"{name} {steps!r}")
  except (OSError, KeyError, ValueError, TypeError, AttributeError, zipfile.BadZipFile) as e:
    raise configs.ConfigError(field, f"{path} is not distillation data written by `mbmf` ({e!r})") from None
  env, obs_dim, action_dim = expert.config.env.name, envs.observation_size(expert.env), expert.env.action_size
  if meta.get("env") != env or obs.shape[1:] != (obs_dim,) or actions.shape[1:] != (action_dim,):
    raise configs.ConfigError(
      field,
      f"{path} holds {meta.get('env')}'s data ({obs.shape[1:]} observations, {actions.shape[1:]} actions), "
      f"not {env}'s (({obs_dim},), ({action_dim},))",
    )
  if not obs.shape[0] == actions.shape[0] == is_val.shape[0] or obs.shape[0] == 0:
    raise configs.ConfigError(
      field, f"{path}: {obs.shape[0]} states, {actions.shape[0]} labels, {is_val.shape[0]} splits"
    )
  if meta.get("expert") != expert_identity(expert):
    raise configs.ConfigError(
      field,
      f"{path} was labelled for another expert than run {expert.index} of {expert.run_dir} at iteration "
      f"{expert.iteration}: the real steps of its states are not this expert's",
    )
  return obs, actions, is_val, meta


def in_place_out(mbmf_dir: Path, out: Optional[Path]) -> Path:
  """The output of an MB-MF directory given as the run: itself (ConfigError 'out' for another)."""
  if out is not None and Path(out).resolve() != Path(mbmf_dir).resolve():
    raise configs.ConfigError("out", f"{out}: an MB-MF directory given as the run ({mbmf_dir}) goes on in place")
  return Path(mbmf_dir)


def prepare(out: Path, config: MBMFConfig, expert: "Expert | RecordedExpert", run_index: int, stages) -> dict:
  """Checks, before anything is written, that `out` is new or holds this config's stages of this
  expert (ConfigError 'out') and that the stages asked can run ('stages'); records both, and
  returns the expert record (`Expert.record`) that the stages go on from.

  A rerun of the expert's MB config whose returns differ (other float sums: another device, as
  when gpu.sh's mbmf task runs its sweep again on a fresh machine) is the same expert to the stages
  that do not read it: once distillation has committed, the later stages go on from the recorded
  expert; before, the record becomes the rerun (MF never reads the expert)."""
  if "ppo" in stages and "distill" not in stages and not (out / "distill").exists():
    raise configs.ConfigError("stages", "ppo fine-tunes the distilled policy: run stage distill first")
  saved_config, saved_expert = out / "config.json", out / rundir.EXPERT_RECORD
  record = expert.record(run_index)
  write = lambda r: rundir.write_text(saved_expert, json.dumps(r, sort_keys=True) + "\n")  # noqa: E731
  if not saved_config.is_file():
    if out.is_dir() and any(p.name != rundir.LOCK_NAME for p in out.iterdir()):
      raise configs.ConfigError("out", f"{out} is not empty and holds no MB-MF config; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    write(record)
    rundir.write_text(saved_config, config.to_json() + "\n")
    return record
  try:
    saved = MBMFConfig.from_dict(json.loads(saved_config.read_text()))
  except (ValueError, TypeError) as e:  # ConfigError and JSON errors are ValueErrors
    raise configs.ConfigError("out", f"{saved_config} is not an MB-MF config ({e}); use another --out") from None
  if saved != config:
    fix = "give the preset and options it was made with" if isinstance(expert, RecordedExpert) else "use another --out"
    raise configs.ConfigError("out", f"{out} holds another MB-MF config ({saved_config}); {fix}")
  saved = json.loads(saved_expert.read_text()) if saved_expert.is_file() else {}
  who = ("run", "run_index", "iteration")
  if any(saved.get(k) != record[k] for k in who):
    raise configs.ConfigError(
      "out",
      f"{out} holds MB-MF stages of another expert (not run {run_index} of {expert.run_dir} at "
      f"iteration {expert.iteration}); use another --out",
    )
  text = lambda returns: [f"{float(r):.6g}" for r in returns]  # noqa: E731 (older records: floats)
  if "returns" not in saved:  # the oldest records: taken for this expert, and left as they are
    return record
  if text(saved["returns"]) == record["returns"]:
    if json.dumps(saved, sort_keys=True) != json.dumps(record, sort_keys=True):  # an older form: completed
      write(record)
    return record
  if "distill" not in committed_stages(out):
    logger.info(f"[mbmf] {out}: the expert is a rerun of its MB config (other returns) and no stage read it yet")
    write(record)
    return record
  if not {"env_steps", "mb_rows"} <= saved.keys():
    raise configs.ConfigError(
      "out",
      f"{out}'s stages were made from another run of this MB config (its MB returns differ), and its "
      "expert.json is of an older form that does not record that run's rows; use another --out",
    )
  logger.info(
    f"[mbmf] {out}: the expert is a rerun of its MB config whose returns differ; the stages go on from "
    "the run they were distilled from (expert.json), and metrics.csv's MB rows are that run's"
  )
  return saved


def committed_stages(out: Path) -> tuple:
  """The stages of the MB-MF directory `out` whose checkpoint has committed (`mbmf.run_stages` reuses
  them instead of running them again), in STAGES order."""
  from mbrl_jax.checkpoint import Checkpointer

  done = []
  for name in STAGES:
    if (Path(out) / name).is_dir():
      ckpt = Checkpointer(Path(out) / name)
      try:
        if ckpt.latest_step() is not None:
          done.append(name)
      finally:
        ckpt.close()
  return tuple(done)


def stage(out: Path, name: str, config: MBMFConfig, like, fn) -> tuple:
  """(params, metrics) of stage `name`: its checkpoint in out/name where one committed, else fn()'s,
  saved (fn None: only a committed one is read)."""
  from mbrl_jax.checkpoint import Checkpointer

  ckpt = Checkpointer(out / name)
  try:
    step = ckpt.latest_step()
    if step is not None:
      params, metrics = ckpt.restore(step, like)
      logger.info(f"[{name}] reusing {ckpt.directory} (step {step})")
    else:
      params, metrics = fn()
      ckpt.save(0 if name == "distill" else config.ppo.num_timesteps, params, config, metrics)
  finally:
    ckpt.close()
  return params, metrics
