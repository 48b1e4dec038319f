"""A training config checked before a run writes anything: every field's
type and range, and the rules across fields, reported all at once."""

from __future__ import annotations

import math

from posejax import configlib, models
from posejax.training import anchors as anchors_lib
from posejax.training import losses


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


def check_config(config, n_devices: int, process_count: int) -> str:
  """The loss's target kind (losses.target_kind), or a ConfigError listing
  every bad field at once, before anything runs."""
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
  return kind
