"""The optimizer: SGD with momentum (or Adam), a step schedule, per-layer
learning-rate multipliers.

The paper's settings (configs/*.py paper preset): CaffeNet base LR 1e-5
times 0.1 every 30 epochs, GoogLeNet 1e-6 times 0.2, VGG16 1e-6 times 0.9,
300 epochs, batch 90. Those rates belong to Caffe's EuclideanLoss
(sum of squares / 2N): use loss kind "squared" with them, which is exactly
that loss, so the gradient, and so the step, is Caffe's. Caffe folds the
learning rate into its momentum buffer (v = m v + lr g) where optax
keeps it outside (v = m v + g, step lr v): the same while the rate is
constant, slightly different for a few steps after each decay.

Multipliers (config.optim.lr_mults: (regex, mult) pairs matched against
"/"-joined parameter paths, first match wins) give the paper's new layers
their larger rate through optax.multi_transform. Weight decay, as Caffe's
weight_decay, goes into the gradient before momentum, on kernels only.
The schedule counts optimizer steps (one per train step, however many
micro-batches it accumulates).
"""

from __future__ import annotations

import re

import jax
import optax


def path_name(path) -> str:
  return "/".join(str(getattr(k, "key", k)) for k in path)


def schedule(optim_config, steps_per_epoch: int, total_steps: int = 0):
  """The base learning rate by optimizer step.

  decay "step" (the paper's): base_lr * decay_factor ** floor(epoch /
  decay_epochs), constant when decay_epochs is 0. decay "cosine": from
  base_lr to 0 over the run's total_steps. Either starts with a linear
  warm-up over warmup_steps: from scratch, Adam's first steps at the full
  rate are where a net without normalization blew up (docs/training.md).
  """
  decay = optim_config.get("decay", "step")
  warmup = int(optim_config.get("warmup_steps", 0))
  base = optim_config.base_lr
  if decay == "cosine":
    if total_steps <= warmup:
      raise ValueError(f"optim.decay cosine needs total_steps ({total_steps})"
                       f" > warmup_steps ({warmup})")
    after = optax.cosine_decay_schedule(base, total_steps - warmup)
  elif decay == "step":
    if optim_config.decay_epochs <= 0:
      after = optax.constant_schedule(base)
    else:
      after = optax.exponential_decay(
          base, transition_steps=max(1, int(optim_config.decay_epochs *
                                            steps_per_epoch)),
          decay_rate=optim_config.decay_factor, staircase=True)
  else:
    raise ValueError(f"optim.decay {decay!r}: use step or cosine")
  if warmup <= 0:
    return after
  return optax.join_schedules(
      [optax.linear_schedule(base / warmup, base, warmup), after], [warmup])


def lr_labels(params, lr_mults) -> tuple[dict, dict]:
  """(labels tree, {label: multiplier}) for multi_transform."""
  patterns = [(re.compile(p), float(m)) for p, m in lr_mults]
  mults = {"base": 1.0}

  def label(path, _):
    name = path_name(path)
    for i, (pattern, mult) in enumerate(patterns):
      if pattern.search(name):
        mults[f"mult{i}"] = mult
        return f"mult{i}"
    return "base"

  labels = jax.tree_util.tree_map_with_path(label, params)
  for i, (_, mult) in enumerate(patterns):  # unused patterns still need a slot
    mults.setdefault(f"mult{i}", mult)
  return labels, mults


def _one(optim_config, lr):
  if optim_config.name == "sgd":
    return optax.sgd(lr, momentum=optim_config.momentum or None)
  if optim_config.name == "adam":
    return optax.adam(lr)
  raise ValueError(f"optimizer {optim_config.name!r}: use sgd or adam")


def make(optim_config, params, steps_per_epoch: int, total_steps: int = 0):
  """(optax transformation, learning-rate schedule of the base group)."""
  base = schedule(optim_config, steps_per_epoch, total_steps)
  labels, mults = lr_labels(params, optim_config.lr_mults)
  # A callable mask: multi_transform hands each group a tree whose other
  # groups' leaves are placeholders, so a fixed mask tree would not match.
  def decay_mask(tree):
    return jax.tree_util.tree_map_with_path(
        lambda path, _: path_name(path).endswith("kernel"), tree)

  def group(mult):
    lr = (lambda step: base(step) * mult) if mult != 1.0 else base
    parts = []
    if optim_config.weight_decay:
      parts.append(optax.add_decayed_weights(optim_config.weight_decay,
                                             decay_mask))
    parts.append(_one(optim_config, lr))
    return optax.chain(*parts)

  tx = optax.multi_transform({k: group(m) for k, m in mults.items()}, labels)
  if optim_config.clip_norm:
    tx = optax.chain(optax.clip_by_global_norm(optim_config.clip_norm), tx)
  return tx, base
