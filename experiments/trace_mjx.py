"""What one batched MJX HalfCheetah control step runs on the device: kernels, their time, the gaps.

    python experiments/trace_mjx.py --batch 30 --steps 20 --variants default ls=4 tol=1e-6

For each variant: times a jitted `lax.scan` of `--steps` random-action control steps (median of
`--repeats` after compiling), then, with --trace, records one call with `jax.profiler` and sums the
device's kernels: how many per control step, their busy time per step against the wall time, and
the kernels taking most time. A variant is `default` or settings `ls=N`, `it=N`, `tol=X` joined by `,`.

With --count (any backend; the CPU is fine): how many Newton iterations and line-search steps the
solver takes per substep, per env and as the batch's maximum, which is what a batched step pays
(a batched `while_loop` runs until its last env is done; MJX's line search is a `scan` of
`lax.cond`s, which under `vmap` run every step).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import gzip
import json
import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import jax
import numpy as np
from bench import timed
from solver_fidelity import make_variant

from mbrl_jax import envs, rollout


def program(env, b, steps):
  run = rollout.make_rollout(env, rollout.random_policy(6), steps)
  return jax.jit(lambda key: run(None, envs.reset_batch(env, key, b), (), key).transitions.reward)


def kernel_summary(trace_dir: str, steps: int, top: int):
  files = glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True)
  files += glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
  if not files:
    print("  no trace file found:", os.listdir(trace_dir))
    return
  with gzip.open(files[0]) as f:
    events = json.load(f)
  events = events["traceEvents"] if isinstance(events, dict) else events
  pnames = {
    e["pid"]: e.get("args", {}).get("name", "")
    for e in events
    if e.get("ph") == "M" and e.get("name") == "process_name"
  }
  tnames = {
    (e["pid"], e["tid"]): e.get("args", {}).get("name", "")
    for e in events
    if e.get("ph") == "M" and e.get("name") == "thread_name"
  }
  dev = {p for p, n in pnames.items() if "GPU" in n or "gpu" in n or "TPU" in n}
  xs = [e for e in events if e.get("ph") == "X" and e.get("pid") in dev and "dur" in e]
  if not xs:
    print("  no device events; processes:", sorted(set(pnames.values())))
    return
  by_thread = collections.Counter((e["pid"], e["tid"]) for e in xs)
  print("  device threads:", {tnames.get(k, k): v for k, v in by_thread.most_common(6)})
  # kernels live on the stream threads; the busiest stream is the program's.
  stream = by_thread.most_common(1)[0][0]
  ks = [e for e in xs if (e["pid"], e["tid"]) == stream]
  busy = sum(e["dur"] for e in ks)
  span = max(e["ts"] + e["dur"] for e in ks) - min(e["ts"] for e in ks)
  print(
    f"  {len(ks) / steps:.0f} kernels per control step on {tnames.get(stream, stream)}; busy "
    f"{busy / steps / 1e3:.3f} ms of {span / steps / 1e3:.3f} ms span per step"
  )
  tot, cnt = collections.Counter(), collections.Counter()
  for e in ks:
    tot[e["name"][:90]] += e["dur"]
    cnt[e["name"][:90]] += 1
  for name, t in tot.most_common(top):
    print(f"    {t / steps:8.1f} us/step  {cnt[name] / steps:6.1f}x  {name}")


def count_iterations(env, b, steps, key):
  """Per substep and env: Newton iterations and line-search steps used -> two [calls, B] arrays."""
  from mujoco.mjx._src import solver  # the counts are read where MJX's loops end

  newton, ls = [], []
  record = lambda out, n: jax.debug.callback(lambda v: out.append(np.asarray(v)), n)
  while_loop, ls_scan = jax.lax.while_loop, solver._while_loop_scan

  def counted_while(cond, body, init):
    out = while_loop(cond, body, init)
    if hasattr(out, "solver_niter"):
      record(newton, out.solver_niter)
    return out

  def counted_scan(cond, body, init, max_iter):
    out = ls_scan(cond, body, init, max_iter)
    record(ls, out.ls_iter)
    return out

  jax.lax.while_loop, solver._while_loop_scan = counted_while, counted_scan
  try:
    jax.block_until_ready(program(env, b, steps)(key))
  finally:
    jax.lax.while_loop, solver._while_loop_scan = while_loop, ls_scan
  # under vmap the callback runs once per env, in order
  return np.stack(newton).reshape(-1, b), np.stack(ls).reshape(-1, b)


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--batch", type=int, default=30)
  p.add_argument("--steps", type=int, default=20)
  p.add_argument("--repeats", type=int, default=5)
  p.add_argument("--variants", nargs="+", default=["default", "ls=4,tol=1e-5"])
  p.add_argument("--trace", action="store_true")
  p.add_argument("--top", type=int, default=25)
  p.add_argument("--count", action="store_true", help="count solver iterations instead of timing")
  args = p.parse_args()
  key = jax.random.PRNGKey(0)
  for spec in args.variants:
    cfg = make_variant(spec)
    env = envs.make_env(dataclasses.replace(cfg, episode_length=args.steps))
    if args.count:
      newton, ls = count_iterations(env, args.batch, args.steps, key)
      print(
        f"{spec:30s} B={args.batch:<4d} Newton iterations per substep: env mean {newton.mean():.2f}, "
        f"batch max {newton.max(1).mean():.2f}; line-search steps per search: env mean {ls.mean():.2f}, "
        f"batch max {ls.max(1).mean():.2f}, at the cap {np.mean(ls >= env.mjx_model.opt.ls_iterations):.0%}",
        flush=True,
      )
      continue
    fn = program(env, args.batch, args.steps)
    first, med = timed(fn, key, repeats=args.repeats)
    print(f"{spec:30s} B={args.batch:<4d} {med / args.steps * 1e3:8.3f} ms/step  compile {first:5.1f}s", flush=True)
    if args.trace:
      with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d, create_perfetto_trace=True):
          jax.block_until_ready(fn(key))
        try:
          kernel_summary(d, args.steps, args.top)
        except Exception as e:  # a trace format this parser does not know must not stop the timings
          print(f"  trace not summarised: {type(e).__name__}: {e}")


if __name__ == "__main__":
  main()
