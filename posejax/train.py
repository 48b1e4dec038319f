"""Trains a pose regressor: `python -m posejax.train --config C --workdir W`.

    python -m posejax.train --config configs/googlepose.py:preset=tiny,scene_dir=D \
        --workdir runs/x [--config.optim.base_lr=1e-4 ...]

Writes W/config.json (the resolved config), W/mean.json (the train mean),
W/metrics.jsonl (one JSON object per logged step, names `split/name_unit`),
W/tb/ (TensorBoard events) and W/checkpoints/ (orbax). Rerunning the same
command resumes from the latest checkpoint, the data stream included, and
ends with the same parameters as a run that was never stopped.

One jit-compiled step runs forward, backward and update; a batch of
config.batch_size is accumulated over config.accum_steps micro-batches inside
that step (the average of the micro-batch gradients is the full batch's
gradient, so the update is the same). The batch is sharded over
every device (data parallel over a 1-D mesh); several hosts join through
jax.distributed (--distributed, docs/training.md). A non-finite loss or
gradient stops the run: the step keeps the last good state, which is saved,
and the command exits non-zero saying where.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pathlib
import sys
import time
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from posejax import atomic, configlib, geometry, models, shards
from posejax.models import layers, xla_cpu
from posejax.training import anchors as anchors_lib
from posejax.training import inference, input_pipeline, logger, losses, optim
from posejax.training import checkpointing
from posejax.training.checkpointing import Checkpointer


class TrainError(RuntimeError):
  """A run that cannot go on; the message says why and what was kept."""


@flax.struct.dataclass
class TrainState:
  """Everything the step reads and writes, saved whole in each checkpoint
  (orbax items: `params` the model's variables, `train` the rest)."""
  step: jax.Array
  params: dict         # what the optimizer moves: {"model": ..., "loss": ...}
  model_state: dict    # the model's other collections (frozen BN statistics)
  opt_state: Any
  bad_step: jax.Array  # the first non-finite step; -1 while there is none

  @property
  def variables(self) -> dict:
    """The model's variables, as model.apply and the Predictor take them."""
    return {"params": self.params["model"], **self.model_state}

  def train_item(self) -> dict:
    """What the checkpoint's `train` item holds."""
    return {"step": self.step, "params_loss": self.params["loss"],
            "opt_state": self.opt_state, "bad_step": self.bad_step}

  @classmethod
  def restore(cls, variables: dict, train_item: dict) -> "TrainState":
    return cls(step=train_item["step"],
               params={"model": variables["params"],
                       "loss": train_item["params_loss"]},
               model_state={k: v for k, v in variables.items()
                            if k != "params"},
               opt_state=train_item["opt_state"],
               bad_step=train_item["bad_step"])


# ---------------------------------------------------------------- the step


def _model_input_shape(config):
  side = input_pipeline.net_side(config)
  return (1, side, side, 3)


def init_state(config, model, tx_factory, steps_per_epoch):
  """The TrainState, initialized (and loaded from init_from)."""
  variables = layers.init_params(model, _model_input_shape(config), config.seed)
  if config.init_from:
    from posejax.models import convert_torch  # pylint: disable=g-import-not-at-top
    variables, loaded, fresh = convert_torch.load_into(variables,
                                                       config.init_from)
    print(f"init_from {config.init_from}: loaded {len(loaded)} arrays, "
          f"{len(fresh)} new ({', '.join(sorted(fresh)[:8])}"
          f"{', ...' if len(fresh) > 8 else ''})", file=sys.stderr)
  params = {"model": variables["params"],
            "loss": losses.init_loss_params(config.loss)}
  tx, sched = tx_factory(params)
  state = TrainState(
      step=jnp.zeros((), jnp.int32), params=params,
      model_state={k: v for k, v in variables.items() if k != "params"},
      # jit: eagerly, every zeros_like of a new shape is its own compile
      # (over 100 of them for GoogLeNet, ~7 s on this CPU).
      opt_state=jax.jit(tx.init)(params),
      bad_step=jnp.full((), -1, jnp.int32))
  return state, tx, sched


def target_scaling(config, stats):
  """(shift, scale) arrays for models.scale_outputs, or (None, None)."""
  if not config.model.normalize_targets:
    return None, None
  return (jnp.asarray(stats["target_mean"], jnp.float32),
          jnp.asarray(stats["target_std"], jnp.float32))


def global_norm(tree) -> jax.Array:
  """sqrt(sum of squares) over every leaf, each summed by xla_cpu.sum_rows.

  Why not optax.tree.norm: XLA's CPU backend rewrites a sum over a long axis
  into reduce-window + reduce loops, and inside the step it fuses the
  gradients' producers into them; with this form VGG16's 224 px step took
  10.4 s against 11.4 s (alone, on one array, optax's norm is faster:
  docs/performance.md). Each leaf keeps its last axis as the lanes of the
  folds: flattened to one column, XLA fused the folds of CaffeNet's fc6
  gradient into one loop of 36 serial sums, 41 ms of its 0.5 s step.
  """
  return jnp.sqrt(sum(xla_cpu.sum_rows(jnp.square(jnp.atleast_1d(x))).sum()
                      for x in jax.tree.leaves(tree)))


def update_if(good, tx, grads, params, opt_state, conditional=None):
  """(params, opt_state) after tx's step where `good`, else unchanged.

  As a conditional (the default on CPU): with the state donated, its update
  runs in place. Why not jnp.where(good, new, old) there: the parameters'
  pass (p - lr (g + m v) for SGD) and the momentum's (g + m v) each read
  both p and v, so written in place each would overwrite what the other
  still reads, and XLA copied fc6's and fc7's kernel and momentum to break
  the cycle; inside the conditional's branch there is no old value left to
  keep. At fc6's size (37.7M) the guarded SGD update took 144 ms as wheres
  (152 donated) and 79 ms as a conditional, donated (docs/performance.md).
  Other backends keep the wheres: a GPU conditional syncs with the host.
  """
  def update(operands):
    params, opt_state, grads = operands
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state

  if conditional is None:
    conditional = xla_cpu.enabled()
  if conditional:
    return jax.lax.cond(good, update, lambda operands: operands[:2],
                        (params, opt_state, grads))
  new_params, new_opt_state = update((params, opt_state, grads))
  keep = lambda new, old: jax.tree.map(
      lambda n, o: jnp.where(good, n, o), new, old)
  return keep(new_params, params), keep(new_opt_state, opt_state)


def make_train_step(config, model, tx, sched, stats=None):
  kind = losses.target_kind(config.loss)
  k = config.accum_steps
  shift, scale = target_scaling(config, stats)
  anchors = anchors_lib.from_stats(config.model, stats, kind)

  def loss_fn(params, model_state, images, poses, rng):
    variables = {"params": params["model"], **model_state}
    pose, extras = model.apply(variables, images, train=True,
                               rngs={"dropout": rng})
    pose, extras, logits = models.decode_outputs(pose, extras, shift, scale,
                                                 anchors)
    loss, parts = losses.total_loss(pose, extras, poses, config.loss,
                                    params["loss"], scale, logits, anchors)
    # The main head's mean |residual| per target dimension (metres,
    # degrees, or the unitless sin/cos/quaternion parts): which part learns.
    resid = jnp.mean(jnp.abs(losses.residual(pose, losses.targets(poses, kind),
                                             kind)), axis=0)
    for name, value in zip(geometry.TARGET_NAMES[kind], resid):
      parts[f"abs_residual_{name}"] = value
    pos_err, rot_err = losses.pose_errors(pose, poses, kind)
    return loss, (parts, pos_err, rot_err)

  grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

  def step_fn(state, batch, base_rng):
    rng = jax.random.fold_in(base_rng, state.step)
    images, poses = batch["image"], batch["pose"]
    b = images.shape[0]
    # Micro-batch j takes rows j, j+k, ...: with the batch sharded over
    # devices in contiguous blocks, every micro-batch stays spread over all
    # devices instead of landing on one.
    def split(x):
      return jnp.swapaxes(x.reshape((b // k, k) + x.shape[1:]), 0, 1)

    # A Python loop (k copies of the step's code), not lax.scan: on XLA's
    # CPU backend the same step ran >10x slower as a scan (1.1-1.3 s vs
    # 0.1 s per GoogLeNet tiny step, measured here), even unrolled.
    grads = jax.tree.map(jnp.zeros_like, state.params)
    loss = jnp.zeros((), jnp.float32)
    auxes = []
    micro_images, micro_poses = split(images), split(poses)
    for j in range(k):
      # Each micro-batch starts once the previous one's gradients exist
      # (xla_cpu.after: XLA:CPU would otherwise run all k side by side).
      images_j = (micro_images[j] if j == 0 else
                  xla_cpu.after(micro_images[j], grads))
      (micro_loss, aux), micro_grads = grad_fn(
          state.params, state.model_state, images_j,
          micro_poses[j], jax.random.fold_in(rng, j))
      grads = jax.tree.map(jnp.add, grads, micro_grads)
      loss = loss + micro_loss
      auxes.append(aux)
    parts = {name: jnp.stack([a[0][name] for a in auxes]) for name in auxes[0][0]}
    pos_err = jnp.concatenate([a[1] for a in auxes])
    rot_err = jnp.concatenate([a[2] for a in auxes])
    grads = jax.tree.map(lambda g: g / k, grads)
    loss = loss / k
    grad_norm = global_norm(grads)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    # Sticky: after the first bad step nothing changes any more, so what the
    # host finds (at its next check) is exactly the last good state.
    good = finite & (state.bad_step < 0)
    params, opt_state = update_if(good, tx, grads, state.params,
                                  state.opt_state)
    new_state = state.replace(
        step=state.step + good.astype(jnp.int32), params=params,
        opt_state=opt_state,
        bad_step=jnp.where((state.bad_step < 0) & ~finite, state.step,
                           state.bad_step))
    metrics = {"train/loss": loss, "train/grad_norm": grad_norm,
               "train/lr": sched(state.step),
               "train/median_position_m": jnp.median(pos_err),
               "train/median_rotation_deg": jnp.median(rot_err)}
    for name, value in parts.items():
      key = name if name.startswith("abs_residual") else f"loss_{name}"
      metrics[f"train/{key}"] = jnp.mean(value)
    if state.params["loss"]:
      metrics["train/s_x"] = state.params["loss"]["s_x"]
      metrics["train/s_q"] = state.params["loss"]["s_q"]
    return new_state, metrics

  return step_fn


def compile_step(config, model, tx, sched, mesh, stats=None):
  repl = NamedSharding(mesh, P())
  data = NamedSharding(mesh, P("data"))
  # The state is donated: the new parameters and momentum are written over
  # the old ones instead of into fresh memory (on CPU each fresh page costs
  # a fault: CaffeNet's batch-16 step touched 526 MB of them, now 369).
  step = jax.jit(make_train_step(config, model, tx, sched, stats),
                 in_shardings=(repl, data, repl), out_shardings=(repl, repl),
                 donate_argnums=(0,))
  return step, repl, data


# --------------------------------------------------------------- the loop


def _steps(config, num_train: int):
  steps_per_epoch = max(1, num_train // config.batch_size)
  if config.total_steps > 0:
    total = config.total_steps
  else:
    total = int(math.ceil(config.total_epochs * steps_per_epoch))
  if total <= 0:
    raise configlib.ConfigError("set config.total_steps or total_epochs > 0")
  return steps_per_epoch, total


# Fields every config has, and what each must hold: (dotted name, check,
# what the check says). Checked before anything is written, all at once.
def _positive_int(v):
  return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _count(v):
  return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _finite(v, low=0.0, high=math.inf, open_low=False):
  return (isinstance(v, (int, float)) and not isinstance(v, bool)
          and math.isfinite(v) and (v > low if open_low else v >= low)
          and v <= high)


def _vector(n, low=0.0, open_low=False):
  return lambda v: (isinstance(v, (list, tuple)) and len(v) == n and
                    all(_finite(x, low, open_low=open_low) for x in v))


_FIELDS = (
    ("batch_size", _positive_int, "a positive integer"),
    ("accum_steps", _positive_int, "a positive integer"),
    ("total_steps", _count, "an integer >= 0 (0: total_epochs decides)"),
    ("total_epochs", _finite, "a number >= 0"),
    ("log_every_steps", _positive_int, "a positive integer"),
    ("eval_every_steps", _count, "an integer >= 0 (0: at the end only)"),
    ("checkpoint_every_steps", _count, "an integer >= 0 (0: at the end only)"),
    ("keep_checkpoints", _positive_int, "a positive integer"),
    ("max_loss_ratio", _finite, "a number >= 0 (0: off)"),
    ("data.crop", _positive_int, "a positive integer (pixels)"),
    ("data.input_size", _count, "an integer >= 0 (0: the crop's side)"),
    ("data.num_threads", _positive_int, "a positive integer"),
    ("data.real_fraction", lambda v: _finite(v, 0.0, 1.0), "in [0, 1]"),
    ("data.photometric", _finite, "a number >= 0"),
    ("data.std", _vector(3, open_low=True), "3 positive numbers"),
    ("data.rotate_deg", _vector(3), "3 numbers >= 0 (degrees)"),
    ("eval.batch_size", _positive_int, "a positive integer"),
    ("eval.max_images", _count, "an integer >= 0"),
    ("model.width", lambda v: _finite(v, open_low=True), "a number > 0"),
    ("loss.w", _vector(6), "6 numbers >= 0, the paper's w for (x, y, z, "
     "pitch, yaw, roll)"),
    ("loss.beta", _finite, "a number >= 0"),
    ("optim.base_lr", lambda v: _finite(v, open_low=True), "a number > 0"),
    ("optim.momentum", lambda v: _finite(v, 0.0, 1.0), "in [0, 1]"),
    ("optim.weight_decay", _finite, "a number >= 0"),
    ("optim.clip_norm", _finite, "a number >= 0 (0: off)"),
    ("optim.warmup_steps", _count, "an integer >= 0"),
)


def _get(config, dotted: str):
  node = config
  for part in dotted.split("."):
    if part not in node:
      return _MISSING
    node = node[part]
  return node


_MISSING = object()


def _check_config(config, n_devices: int, process_count: int):
  """ConfigError listing every bad field at once, before anything runs."""
  bad = []
  for field, ok, what in _FIELDS:
    v = _get(config, field)
    if v is not _MISSING and not ok(v):
      bad.append(f"{field}={v!r}: must be {what}")
  b, k = config.batch_size, config.accum_steps
  if _positive_int(b) and _positive_int(k):
    if b % k:
      bad.append(f"batch_size={b}: not a multiple of accum_steps {k}")
    elif (b // k) % n_devices:
      bad.append(f"batch_size={b}: the micro-batch {b // k} (batch_size / "
                 f"accum_steps) does not split over {n_devices} devices")
    if b % process_count:
      bad.append(f"batch_size={b}: does not split over {process_count} "
                 "processes")
  steps, epochs = config.total_steps, config.total_epochs
  if _count(steps) and _finite(epochs) and steps == 0 and epochs == 0:
    bad.append("total_steps=0, total_epochs=0: set one of them > 0")
  warm = config.optim.get("warmup_steps", 0)
  if _count(steps) and _count(warm) and 0 < steps <= warm:
    bad.append(f"optim.warmup_steps={warm}: must end before total_steps="
               f"{steps}")
  try:
    kind = losses.target_kind(config.loss)
  except ValueError as e:
    bad.append(str(e))
    kind = None
  try:
    models.get_model_cls(config.model.name)
  except (KeyError, ValueError) as e:
    bad.append(str(e).strip("'\""))
  k = config.model.get("rotation_anchors", 0)
  if kind and k and not anchors_lib.rotation_dims(kind):
    bad.append(
        f"model.rotation_anchors={k} classifies the rotation's unitless part "
        f"(yaw's sin/cos, or a quaternion), which the {kind} target of "
        f"loss.rotation {config.loss.get('rotation')!r} does not have: add "
        "--config.model.rotation_anchors=0, or use loss.rotation yaw_sincos")
  if bad:
    raise configlib.ConfigError(
        f"config has {len(bad)} bad field{'s' if len(bad) > 1 else ''} "
        "(nothing was written): " + "; ".join(bad))


def evaluate(predictor, splits, max_images: int) -> dict:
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
  _check_config(config, len(jax.devices()), jax.process_count())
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
    return _run(config, workdir, sources, evals, allow_config_change,
                progress)


def _run(config, workdir, sources, evals, allow_config_change, progress):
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
  kind = losses.target_kind(config.loss)
  stats = input_pipeline.load_or_compute_stats(
      workdir, sources, kind, config.model,
      # Configs without the field subtract the train set's mean.
      config.data.get("mean", ()))
  mean = stats["mean"]
  ds = input_pipeline.train_dataset(config, sources, mean, pi, pc,
                                   total_steps)

  model = models.build(config.model, kind)
  state, tx, sched = init_state(
      config, model,
      lambda p: optim.make(config.optim, p, steps_per_epoch, total_steps),
      steps_per_epoch)
  # Auto axes: XLA places the collectives; Explicit (the default now) would
  # make every op that mixes batch rows (median, sort) spell out a reshard.
  mesh = jax.make_mesh((len(devices),), ("data",), devices=devices,
                       axis_types=(jax.sharding.AxisType.Auto,))
  step_fn, repl, data_sharding = compile_step(config, model, tx, sched, mesh,
                                              stats)

  ckpt = Checkpointer(workdir / "checkpoints", config.checkpoint_every_steps,
                      config.keep_checkpoints)
  train_leaves, train_def = jax.tree.flatten(state.train_item())
  variables = state.variables
  start = 0
  latest, restored, failed, corrupt = None, None, {}, {}
  for step in sorted(ckpt.all_steps(), reverse=True):
    try:
      restored = ckpt.restore(step, variables, train_leaves)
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
  if restored is not None:
    variables, leaves, data_state = restored
    state = TrainState.restore(variables, jax.tree.unflatten(train_def, leaves))
    start = int(data_state["next_batch"])
    if start != int(state.step):
      raise TrainError(f"{ckpt.directory}/{latest}: data state "
                       f"{start} != step {int(state.step)}")
    print(f"resuming {workdir} at step {start}", file=sys.stderr)
    # As host values, placed below like a fresh state: orbax commits them
    # to this process's device, and jax will not move a committed array
    # onto another process's devices.
    state = jax.device_get(state)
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
      predictor = inference.Predictor(config, variables, stats)
    predictor.variables = variables
    return evaluate(predictor, evals, config.eval.max_images)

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


# ---------------------------------------------------------------- the CLI


def add_xla_flags(flags: str) -> None:
  """Appends `flags` to XLA_FLAGS; XLA reads it once, when jax first runs."""
  current = os.environ.get("XLA_FLAGS", "")
  new = [f for f in flags.split() if f not in current.split()]
  if not new:  # none, or all already there (a second config in one process)
    return
  from jax._src import xla_bridge  # pylint: disable=g-import-not-at-top
  if xla_bridge.backends_are_initialized():
    raise TrainError(f"xla_flags {' '.join(new)!r}: jax has already started, "
                     "so XLA would ignore them; set XLA_FLAGS before running")
  os.environ["XLA_FLAGS"] = " ".join(current.split() + new)


def main(argv=None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  try:
    spec, overrides, rest = configlib.split_argv(argv)
  except configlib.ConfigError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  parser = argparse.ArgumentParser(
      prog="python -m posejax.train",
      description="Train a pose regressor (see docs/training.md). Config: "
      "--config configs/X.py[:preset=tiny|demo|paper,scene_dir=D] and "
      "--config.a.b=v overrides.")
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--distributed", action="store_true",
                      help="call jax.distributed.initialize() first (one "
                      "process per host; see docs/training.md); on a "
                      "cluster jax finds the rest itself, elsewhere give "
                      "the three flags below")
  parser.add_argument("--coordinator_address",
                      help="host:port of process 0 (with --distributed)")
  parser.add_argument("--num_processes", type=int)
  parser.add_argument("--process_id", type=int)
  parser.add_argument("--config_changed_ok", action="store_true",
                      help="resume a workdir whose config.json differs")
  parser.add_argument("--no_progress", action="store_true")
  args = parser.parse_args(rest)
  if spec is None:
    parser.error("--config is required")
  try:
    config = configlib.load(spec, overrides)
  except configlib.ConfigError as e:
    print(f"error: {spec.partition(':')[0]}: {e}", file=sys.stderr)
    return 2
  add_xla_flags(config.get("xla_flags", ""))
  if args.distributed:
    jax.distributed.initialize(args.coordinator_address, args.num_processes,
                               args.process_id)
  elif args.coordinator_address or args.num_processes or args.process_id:
    parser.error("--coordinator_address, --num_processes and --process_id "
                 "need --distributed")
  try:
    train(config, args.workdir, args.config_changed_ok,
          progress=not args.no_progress)
  except (input_pipeline.DataError, shards.ShardError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  except (configlib.ConfigError, TrainError, FileNotFoundError,
          inference.WorkdirError, checkpointing.CheckpointSaveError,
          logger.MetricsError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  except OSError as e:  # a read-only or full --workdir
    print(f"error: {atomic.describe(e)}", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
