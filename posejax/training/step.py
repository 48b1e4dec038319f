"""The train step: its state, its initialization, and one jit-compiled
forward, backward and update over config.accum_steps micro-batches.

The batch of config.batch_size is accumulated over config.accum_steps
micro-batches inside the step (the average of the micro-batch gradients is
the full batch's gradient, so the update is the same). A non-finite loss or
gradient leaves the state as it was and records the step (bad_step), so the
loop (training.trainer) can stop with the last good state.

The step's sums, its micro-batch order and its guarded update take the
backend's forms (posejax.models.backends): XLA:CPU's on the CPU.
"""

from __future__ import annotations

import sys
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from posejax import geometry, models
from posejax.models.backends import Backend
from posejax.training import anchors as anchors_lib
from posejax.training import losses, preprocessing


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


def _model_input_shape(config):
  side = preprocessing.net_side(config)
  return (1, side, side, 3)


def init_state(config, model, backend: Backend, tx_factory):
  """The TrainState, initialized (and loaded from init_from)."""
  variables = backend.init_variables(model, _model_input_shape(config),
                                     config.seed)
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


def global_norm(tree, sum_rows) -> jax.Array:
  """sqrt(sum of squares) over every leaf, each summed by the backend's
  sum_rows (backends.Backend; XLA:CPU's folds on the CPU).

  Why not optax.tree.norm: XLA's CPU backend rewrites a sum over a long axis
  into reduce-window + reduce loops, and inside the step it fuses the
  gradients' producers into them; with this form VGG16's 224 px step took
  10.4 s against 11.4 s (alone, on one array, optax's norm is faster:
  docs/performance.md). Each leaf keeps its last axis as the lanes of the
  folds: flattened to one column, XLA fused the folds of CaffeNet's fc6
  gradient into one loop of 36 serial sums, 41 ms of its 0.5 s step.
  """
  return jnp.sqrt(sum(sum_rows(jnp.square(jnp.atleast_1d(x))).sum()
                      for x in jax.tree.leaves(tree)))


def update_if(good, tx, grads, params, opt_state, conditional: bool):
  """(params, opt_state) after tx's step where `good`, else unchanged.

  As a conditional (the backend's conditional_update: on CPU), with the state donated, its update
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

  if conditional:
    return jax.lax.cond(good, update, lambda operands: operands[:2],
                        (params, opt_state, grads))
  new_params, new_opt_state = update((params, opt_state, grads))
  keep = lambda new, old: jax.tree.map(
      lambda n, o: jnp.where(good, n, o), new, old)
  return keep(new_params, params), keep(new_opt_state, opt_state)


def make_train_step(config, kind: str, model, backend: Backend, tx, sched,
                    stats=None):
  """step(state, batch, base_rng) -> (state, metrics); kind: the loss's
  target kind (losses.target_kind(config.loss), computed once by the
  caller), model: built with backend.ops."""
  k = config.accum_steps
  shift, scale = target_scaling(config, stats)
  anchors = anchors_lib.from_stats(config.model, stats, kind)

  def loss_fn(params, model_state, images, poses, rng):
    variables = {"params": params["model"], **model_state}
    pose, extras = model.apply(variables, images, train=True,
                               rngs={"dropout": rng})
    pose, extras, logits = models.decode_outputs(pose, extras, shift, scale,
                                                 anchors)
    loss, parts = losses.total_loss(pose, extras, poses, config.loss, kind,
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
      # (backend.after: XLA:CPU would otherwise run all k side by side).
      images_j = (micro_images[j] if j == 0 else
                  backend.after(micro_images[j], grads))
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
    grad_norm = global_norm(grads, backend.sum_rows)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    # Sticky: after the first bad step nothing changes any more, so what the
    # host finds (at its next check) is exactly the last good state.
    good = finite & (state.bad_step < 0)
    params, opt_state = update_if(good, tx, grads, state.params,
                                  state.opt_state, backend.conditional_update)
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


def compile_step(config, kind: str, model, backend: Backend, tx, sched, mesh,
                 stats=None):
  """The jitted step over `mesh` (batch sharded on "data", the rest
  replicated), and those two shardings."""
  repl = NamedSharding(mesh, P())
  data = NamedSharding(mesh, P("data"))
  # The state is donated: the new parameters and momentum are written over
  # the old ones instead of into fresh memory (on CPU each fresh page costs
  # a fault: CaffeNet's batch-16 step touched 526 MB of them, now 369).
  step = jax.jit(make_train_step(config, kind, model, backend, tx, sched,
                                 stats),
                 in_shardings=(repl, data, repl), out_shardings=(repl, repl),
                 donate_argnums=(0,))
  return step, repl, data
