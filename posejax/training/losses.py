"""Pose losses, picked by config.loss.name, over the heads a model returns.

euclidean: the paper's weighted Euclidean loss over the target vector
  (loss.rotation: "euler" is the paper's P = [x, y, z, pitch, yaw, roll],
  "yaw_sincos" the same with yaw as (sin, cos), "quat" xyz + quaternion):
  kind="norm" is ||w * r||_2 as the paper writes it, kind="squared" is
  Caffe's EuclideanLoss sum ||w * r||^2 / (2N), the loss the paper's
  learning rates were tuned for. The residual r = P_hat - P is taken in
  loss.units: "raw" (metres, degrees: the paper's, where w = 1 lets a
  degree weigh as much as a metre, so the angles outweigh position ~50x on
  a stadium), "radians" (metres, radians) or "standardized" (each target
  dimension divided by the RMS std, over the train labels, of its unit
  group: position, angles in degrees, unitless parts; `group_scale`), so
  w = 1 weighs one spread of position like one spread of rotation. Angle residuals are
  wrapped to (-180, 180] when wrap_angles is on (default): a prediction of
  179 deg for a label of -179 deg is 2 deg off, not 358; off reproduces the
  paper literally.
posenet: Kendall 2015's ||x_hat - x|| + beta ||q_hat - q/|q|||.
Either one can learn its position/rotation balance instead (learn_weights,
Kendall 2017): L_x exp(-s_x) + s_x + L_q exp(-s_q) + s_q, with (s_x, s_q)
trained beside the model (`init_loss_params`).
Auxiliary heads add their own loss times config.loss.aux_weights[name].
With anchors (config.model.anchors, rotation_anchors; posejax.training.anchors)
each head adds loss.anchor_weight times the cross-entropy of each set's
logits against the label's nearest anchor, as "<head>_anchor" (position)
and "<head>_rotation_anchor" in the parts.
"""

from __future__ import annotations

import jax.numpy as jnp
import ml_collections

from posejax import geometry
from posejax.training import anchors as anchors_lib

NAMES = ("euclidean", "posenet")
# loss.rotation -> the target kind the heads regress (geometry.TARGET_WIDTH).
ROTATIONS = {"euler": "pose6", "yaw_sincos": "pose7sc", "quat": "pose7"}
UNITS = ("raw", "radians", "standardized")


def target_kind(loss_config: ml_collections.ConfigDict) -> str:
  if loss_config.name not in NAMES:
    raise ValueError(f"loss {loss_config.name!r} is not known; choose one of "
                     f"{', '.join(NAMES)}")
  if loss_config.name == "posenet":
    return "pose7"
  rotation = loss_config.get("rotation", "euler")
  if rotation not in ROTATIONS:
    raise ValueError(f"loss.rotation {rotation!r} is not known; choose one "
                     f"of {', '.join(ROTATIONS)}")
  return ROTATIONS[rotation]


def targets(labels, kind: str):
  """[N, 10] label rows -> the regression target of `kind`."""
  return geometry.target_from_label(labels, kind)


def _norm(r):
  # A tiny floor keeps the gradient finite where a residual is exactly 0
  # (d||r||/dr is 0/0 there); it moves the loss by 1e-6 at most.
  return jnp.sqrt(jnp.sum(jnp.square(r), axis=-1) + 1e-12)


def _reduce(r, kind: str):
  """Batch loss of residual rows r [N, d]: mean norm, or Caffe's sum/2N."""
  if kind == "norm":
    return jnp.mean(_norm(r))
  if kind == "squared":
    return jnp.sum(jnp.square(r)) / (2.0 * r.shape[0])
  raise ValueError(f"loss kind {kind!r}: use norm or squared")


def unit_groups(target_kind: str) -> list[list[int]]:
  """Target dimensions that share a unit: position (metres), the angles in
  degrees, and the unitless rest (sin/cos, quaternion)."""
  n = geometry.TARGET_WIDTH[target_kind]
  angles = list(geometry.TARGET_ANGLE_DIMS[target_kind])
  rest = [i for i in range(3, n) if i not in angles]
  return [g for g in ([0, 1, 2], angles, rest) if g]


def group_scale(std, target_kind: str):
  """Per-dimension divisor for "standardized" residuals: the RMS of the
  stds over each dimension's unit group.

  Shared within a group, so one spread of position weighs like one spread
  of rotation while a dimension that barely varies does not get a huge
  weight: on the stadium the camera height's std is 0.03 m against 13 m
  for x, and divided by its own std a 2 cm height error would cost as
  much as 9 m along x.
  """
  out = jnp.ones_like(std)
  for g in unit_groups(target_kind):
    idx = jnp.asarray(g)
    out = out.at[idx].set(jnp.sqrt(jnp.mean(jnp.square(std[idx]))))
  return out


def residual(pred, target, target_kind: str = "pose6",
             wrap_angles: bool = True, units: str = "raw", scale=None):
  """P_hat - P in `units` (angle dimensions wrapped when wrap_angles).

  scale: the per-dimension std of the targets, needed for "standardized".
  """
  r = jnp.asarray(pred) - jnp.asarray(target)
  angles = list(geometry.TARGET_ANGLE_DIMS[target_kind])
  if wrap_angles and angles:
    r = r.at[..., angles].set(geometry.wrap_deg(r[..., angles]))
  if units == "radians" and angles:
    r = r.at[..., angles].multiply(jnp.pi / 180.0)
  elif units == "standardized":
    if scale is None:
      raise ValueError("loss.units 'standardized' needs the targets' std "
                       "(config.model.normalize_targets)")
    r = r / group_scale(jnp.asarray(scale, r.dtype), target_kind)
  elif units not in UNITS:
    raise ValueError(f"loss.units {units!r}: use one of {', '.join(UNITS)}")
  return r


def euclidean(pred, target, w=(1.0,) * 6, kind: str = "squared",
              wrap_angles: bool = True, target_kind: str = "pose6",
              units: str = "raw", scale=None):
  """The paper's loss; also returns its position and rotation parts.

  w holds the paper's six weights (x, y, z, pitch, yaw, roll); each target
  dimension takes its own (a yaw sin/cos pair both take yaw's).
  """
  w = jnp.asarray(w, pred.dtype)[jnp.asarray(
      geometry.TARGET_W_INDEX[target_kind])]
  r = residual(pred, target, target_kind, wrap_angles, units, scale) * w
  return _reduce(r, kind), _reduce(r[:, :3], kind), _reduce(r[:, 3:], kind)


def posenet(pred, target, beta: float = 500.0, kind: str = "norm"):
  """PoseNet's loss (q_hat is not normalized, as in Kendall 2015)."""
  q = target[:, 3:7]
  q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
  lx = _reduce(pred[:, :3] - target[:, :3], kind)
  lq = _reduce(pred[:, 3:7] - q, kind)
  return lx + beta * lq, lx, lq


def init_loss_params(loss_config) -> dict:
  """Trainable loss parameters: Kendall 2017's (s_x, s_q) when learned."""
  if not loss_config.learn_weights:
    return {}
  return {"s_x": jnp.asarray(loss_config.init_s_x, jnp.float32),
          "s_q": jnp.asarray(loss_config.init_s_q, jnp.float32)}


def head_loss(pred, target, loss_config, kind: str, loss_params, scale=None):
  """(loss, position part, rotation part) of one head; kind: the target
  kind (target_kind(loss_config), computed once by the caller)."""
  if loss_config.name == "euclidean":
    loss, lx, lq = euclidean(pred, target, tuple(loss_config.w),
                             loss_config.kind, loss_config.wrap_angles,
                             kind, loss_config.get("units", "raw"), scale)
  else:
    loss, lx, lq = posenet(pred, target, loss_config.beta, loss_config.kind)
  if loss_params:
    sx, sq = loss_params["s_x"], loss_params["s_q"]
    loss = lx * jnp.exp(-sx) + sx + lq * jnp.exp(-sq) + sq
  return loss, lx, lq


def total_loss(pose, extras, labels, loss_config, kind: str,
               loss_params=None, scale=None, anchor_logits=None, anchors=()):
  """Weighted sum over the main head (weight 1) and the aux heads by key.

  Returns (loss, parts): parts["main"] and parts[<aux head>] are each head's
  loss, parts["main_position"] and parts["main_rotation"] the main head's
  two parts. A head named in aux_weights that the model does not have is an
  error, so a misspelt key cannot silently drop a head. scale: the targets'
  std (loss.units "standardized"). anchor_logits: {head: {set name: [N, K]}}
  (models.decode_outputs) for the run's anchors.AnchorSet's.
  """
  target = targets(labels, kind)
  main, lx, lq = head_loss(pose, target, loss_config, kind, loss_params,
                           scale)
  parts = {"main": main, "main_position": lx, "main_rotation": lq}
  total = main
  for name, weight in dict(loss_config.aux_weights).items():
    if weight == 0:
      continue
    if name not in extras:
      raise KeyError(f"config.loss.aux_weights names head {name!r} but the "
                     f"model returns {sorted(k for k in extras if k != 'pre_logits')}")
    parts[name] = head_loss(extras[name], target, loss_config, kind,
                            loss_params, scale)[0]
    total = total + weight * parts[name]
  if anchor_logits:
    head_weights = {"main": 1.0, **dict(loss_config.aux_weights)}
    for head, by_set in anchor_logits.items():
      if head_weights.get(head, 0) == 0:
        continue
      for s in anchors:
        ce = anchors_lib.cross_entropy(by_set[s.name],
                                       target[:, list(s.dims)], s.centres)
        parts[f"{head}_{s.loss_suffix}"] = ce
        total = total + head_weights[head] * loss_config.anchor_weight * ce
  return total, parts


def pose_errors(pred, labels, kind: str):
  """Position error (m) and geodesic rotation error (deg) per image."""
  r_pred, _ = geometry.matrix_from_target(pred, kind)
  r_true, p_true = geometry.pose_from_label(labels)
  return (geometry.position_error_m(pred[:, :3], p_true),
          geometry.rotation_error_deg(r_pred, r_true))
