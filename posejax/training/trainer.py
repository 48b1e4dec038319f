"""The training loop: `train(config, workdir)` runs or resumes a run.

Writes W/config.json (the resolved config), W/mean.json (the train mean),
W/metrics.jsonl (one JSON object per logged step, names `split/name_unit`),
W/tb/ (TensorBoard events), W/localizer.json (the scene facts a query
needs) and W/checkpoints/ (orbax). Rerunning the same command resumes from
the latest intact checkpoint, the data stream included, and ends with the
same parameters as a run that was never stopped.

The batch is sharded over every device (data parallel over a 1-D mesh);
several hosts join through jax.distributed (posejax.train --distributed).
A non-finite loss or gradient stops the run: the step (training.step)
keeps the last good state, which is saved, and TrainError says where.
"""

from __future__ import annotations

import contextlib
import json
import math
import pathlib
import sys
import time

import jax
import numpy as np

from posejax import atomic, configlib, geometry, models, shards
from posejax.models import backends
from posejax.training import checkpointing, inference, input_pipeline, logger
from posejax.training import optim, validation
from posejax.training.checkpointing import Checkpointer
from posejax.training.step import TrainState, compile_step, init_state


class TrainError(RuntimeError):
  """A run that cannot go on; the message says why and what was kept."""


def _steps(config, num_train: int):
  steps_per_epoch = max(1, num_train // config.batch_size)
  if config.total_steps > 0:
    total = config.total_steps
  else:
    total = int(math.ceil(config.total_epochs * steps_per_epoch))
  if total <= 0:
    raise configlib.ConfigError("set config.total_steps or total_epochs > 0")
  return steps_per_epoch, total


def evaluate_splits(predictor, splits, max_images: int) -> dict:
  """Median / mean errors per split: {"testA/median_position_m": ...}."""
  out = {}
  for name, split in splits.items():
    n = len(split)
    take = (np.arange(n) if not max_images or n <= max_images else
            np.unique(np.linspace(0, n - 1, max_images).astype(int)))
    images = np.stack([split[int(i)]["image"] for i in take])
    truth = np.stack([split[int(i)]["pose"] for i in take]).astype(np.float64)
    pos, rot = geometry.label_errors(predictor(images), truth)
    out.update({f"{name}/median_position_m": float(np.median(pos)),
                f"{name}/median_rotation_deg": float(np.median(rot)),
                f"{name}/mean_position_m": float(np.mean(pos)),
                f"{name}/mean_rotation_deg": float(np.mean(rot)),
                f"{name}/num_images": int(len(take))})
  return out


def check_divergence(loss: float, first: float, ratio: float, step: int,
                     directory) -> None:
  """TrainError when the logged loss has grown past ratio x the first."""
  if ratio and first is not None and loss > ratio * abs(first):
    raise TrainError(
        f"train loss {loss:.4g} at step {step} is over {ratio:g}x its first "
        f"logged value {first:.4g}: the run is diverging; stopped without "
        f"saving this state (earlier checkpoints are in {directory}). Lower "
        "config.optim.base_lr, add optim.warmup_steps or optim.clip_norm, "
        "or set config.max_loss_ratio=0 to let it run")


def _write_config(workdir: pathlib.Path, config, allow_change: bool) -> None:
  path = workdir / "config.json"
  new = json.loads(configlib.to_json(config))
  if path.exists() and not allow_change:
    try:
      old = atomic.checked(json.loads(path.read_text()), path, TrainError)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise TrainError(f"{path}: not valid JSON ({e})") from None
    if old != new:
      diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
      raise TrainError(f"{path}: this workdir was started with a different "
                       f"config (fields {', '.join(diff)} differ); use a new "
                       "--workdir, or --config_changed_ok to resume anyway")
  shards.write_json_atomic(path, atomic.with_checksum(new))


def train(config, workdir, allow_config_change: bool = False,
          progress: bool = True) -> dict:
  """Runs (or resumes) training; returns the last logged metrics."""
  workdir = pathlib.Path(workdir)
  kind = validation.check_config(config, len(jax.devices()),
                                 jax.process_count())
  # The data is opened before anything is written, so a run that cannot
  # start (a wrong scene_dir) leaves no config.json to refuse its fix with.
  sources = input_pipeline.train_sources(config)
  evals = input_pipeline.eval_sources(config)
  workdir.mkdir(parents=True, exist_ok=True)
  # One writer per workdir: two runs on one workdir interleaved their
  # metrics and both died in orbax. The lock goes with the process (flock).
  # Process 0 holds it for a multi-process run (its processes share it).
  lock = (atomic.exclusive(workdir / "train.lock", "posejax.train",
                           error=TrainError)
          if jax.process_index() == 0 else contextlib.nullcontext())
  with lock:
    return _run(config, kind, workdir, sources, evals, allow_config_change,
                progress)


def _restore(ckpt: Checkpointer, state: TrainState, workdir):
  """(state, first step) from the newest intact checkpoint, or (state, 0).

  A damaged step newer than an intact one is moved aside with a warning;
  every step damaged, or none fitting this config, is a TrainError.
  """
  train_leaves, train_def = jax.tree.flatten(state.train_item())
  latest, restored, failed, corrupt = None, None, {}, {}
  for step in sorted(ckpt.all_steps(), reverse=True):
    try:
      restored = ckpt.restore(step, state.variables, train_leaves)
      latest = step
      break
    except checkpointing.CorruptCheckpoint as e:  # its recorded sums differ
      failed[step] = corrupt[step] = str(e)
    except Exception as e:  # pylint: disable=broad-except
      # orbax and TensorStore raise many types for a damaged file; the
      # first line names it, the rest is a spec dump.
      failed[step] = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
  if corrupt and restored is None and len(corrupt) == len(failed):
    raise TrainError(f"every checkpoint of {workdir} is corrupt (newest: "
                     f"{corrupt[max(corrupt)]}); move {ckpt.directory} aside "
                     "to start over, or use a new --workdir")
  if failed and restored is None:
    # Every checkpoint fails alike: not a damaged file but a run that does
    # not fit them (another model or optimizer); nothing is moved.
    step, why = max(failed.items())
    raise TrainError(f"{ckpt.directory}/{step}: cannot restore ({why}); no "
                     "checkpoint of this workdir fits this config: use a new "
                     "--workdir")
  for step, why in sorted(failed.items()):
    moved = ckpt.quarantine(step)  # damaged: newer than a good one
    print(f"warning: {ckpt.directory}/{step} cannot be read ({why}); moved "
          f"to {moved}; resuming from step {latest}", file=sys.stderr)
  if restored is None:
    return state, 0
  variables, leaves, data_state = restored
  state = TrainState.restore(variables, jax.tree.unflatten(train_def, leaves))
  start = int(data_state["next_batch"])
  if start != int(state.step):
    raise TrainError(f"{ckpt.directory}/{latest}: data state "
                     f"{start} != step {int(state.step)}")
  print(f"resuming {workdir} at step {start}", file=sys.stderr)
  # As host values, placed like a fresh state by the caller: orbax commits
  # them to this process's device, and jax will not move a committed array
  # onto another process's devices.
  return jax.device_get(state), start


def _run(config, kind, workdir, sources, evals, allow_config_change,
         progress):
  """train() after its checks, holding the workdir's lock."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  pi, pc = jax.process_index(), jax.process_count()
  devices = jax.devices()
  if pi == 0:
    _write_config(workdir, config, allow_config_change)
    # The scene facts a query needs (shard size, camera, frame), so the
    # workdir predicts and exports without its scene directory.
    inference.write_facts(workdir, str(config.scene_dir))

  num_train = sum(len(s) for s in sources.values())
  steps_per_epoch, total_steps = _steps(config, num_train)
  stats = input_pipeline.load_or_compute_stats(
      workdir, sources, kind, config.model,
      # Configs without the field subtract the train set's mean.
      config.data.get("mean", ()))
  mean = stats["mean"]
  ds = input_pipeline.train_dataset(config, sources, mean, pi, pc,
                                   total_steps)

  # The one choice of forms for this run: XLA:CPU's on the CPU.
  backend = backends.for_platform()
  model = models.build(config.model, kind, backend.ops)
  state, tx, sched = init_state(
      config, model, backend,
      lambda p: optim.make(config.optim, p, steps_per_epoch, total_steps))
  # Auto axes: XLA places the collectives; Explicit (the default now) would
  # make every op that mixes batch rows (median, sort) spell out a reshard.
  mesh = jax.make_mesh((len(devices),), ("data",), devices=devices,
                       axis_types=(jax.sharding.AxisType.Auto,))
  step_fn, repl, data_sharding = compile_step(config, kind, model, backend,
                                              tx, sched, mesh, stats)

  ckpt = Checkpointer(workdir / "checkpoints", config.checkpoint_every_steps,
                      config.keep_checkpoints)
  state, start = _restore(ckpt, state, workdir)
  state = jax.device_put(state, repl)
  base_rng = jax.device_put(jax.random.key_data(jax.random.key(config.seed)),
                            repl)
  first_loss = logger.first_logged_loss(workdir / "metrics.jsonl", start)
  log = logger.MetricsLog(workdir, start, pi == 0)

  def save(step, force):
    ckpt.save(step, state.variables, jax.tree.leaves(state.train_item()),
              {"next_batch": int(step)}, force=force)

  predictor = None

  def run_eval():
    nonlocal predictor
    if not evals or pi != 0:  # process 0 logs, so it alone evaluates
      return {}
    variables = state.variables
    if pc > 1:  # its own replica, so the forward runs on its devices alone
      variables = jax.tree.map(lambda x: x.addressable_data(0), variables)
    if predictor is None:  # one predictor, so its forward compiles once
      predictor = inference.Predictor(config, variables, stats,
                                      ops=backend.ops)
    predictor.variables = variables
    return evaluate_splits(predictor, evals, config.eval.max_images)

  batches = input_pipeline.iterate(ds, start, config.data.num_threads)
  bar = tqdm(total=total_steps * config.batch_size,
             initial=start * config.batch_size, unit="img", unit_scale=True,
             disable=not progress or pi != 0, dynamic_ncols=True,
             desc=f"train {config.model.name}")
  last = {}
  t_log, step_log = time.time(), start
  pending = []
  try:
    for step in range(start, total_steps):
      local = next(batches)
      batch = {k: jax.make_array_from_process_local_data(data_sharding, v)
               for k, v in local.items()}
      state, metrics = step_fn(state, batch, base_rng)
      pending.append(metrics)
      done = step + 1
      bar.update(config.batch_size)
      is_last = done == total_steps
      wants_ckpt = is_last or (config.checkpoint_every_steps > 0 and
                               done % config.checkpoint_every_steps == 0)
      wants_log = is_last or done % config.log_every_steps == 0
      wants_eval = is_last or (config.eval_every_steps > 0 and
                               done % config.eval_every_steps == 0)
      if not (wants_ckpt or wants_log or wants_eval):
        continue
      bad = int(state.bad_step)
      if bad >= 0:
        save(bad, force=True)
        ckpt.wait()
        raise TrainError(
            f"loss or gradient became non-finite at step {bad} (batch "
            f"{bad}); stopped. The last good state (step {bad}) is saved in "
            f"{ckpt.directory}/{bad}; lower config.optim.base_lr or set "
            "config.optim.clip_norm and rerun with a new --workdir")
      if wants_log:
        fetched = jax.device_get(pending)
        now = time.time()
        row = {k: float(np.mean([m[k] for m in fetched])) for k in fetched[-1]}
        row["train/lr"] = float(fetched[-1]["train/lr"])
        row["train/images_per_s"] = ((done - step_log) * config.batch_size /
                                     max(now - t_log, 1e-9))
        row["train/epoch"] = done / steps_per_epoch
        pending, t_log, step_log = [], now, done
        if first_loss is None:
          first_loss = row["train/loss"]
        else:
          try:
            check_divergence(row["train/loss"], first_loss,
                             config.get("max_loss_ratio", 0.0), done,
                             ckpt.directory)
          except TrainError:
            log.write(done, row)  # the curve shows the step that stopped it
            raise
        bar.set_postfix(loss=f"{row['train/loss']:.3g}",
                        pos=f"{row['train/median_position_m']:.3g}m",
                        rot=f"{row['train/median_rotation_deg']:.3g}deg")
        if wants_eval:
          row.update(run_eval())
          t_log = time.time()  # eval time is not training throughput
        log.write(done, row)
        last = row
      elif wants_eval:
        row = run_eval()
        log.write(done, row)
        last.update(row)
      if wants_ckpt:
        save(done, force=is_last)
    ckpt.wait()
  finally:
    bar.close()
    log.close()
    ckpt.close()
  return last
