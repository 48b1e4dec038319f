"""Pose losses, picked by config.loss.name, over the heads a model returns.

euclidean: the paper's weighted Euclidean loss over P = [x, y, z, pitch,
  yaw, roll] (metres, degrees): kind="norm" is ||w * (P_hat - P)||_2 as the
  paper writes it, kind="squared" is Caffe's EuclideanLoss
  sum ||w * (P_hat - P)||^2 / (2N), the loss the paper's learning rates were
  tuned for. Angle residuals are wrapped to (-180, 180] when wrap_angles is
  on (default): a prediction of 179 deg for a label of -179 deg is 2 deg
  off, not 358; off reproduces the paper literally.
posenet: Kendall 2015's ||x_hat - x|| + beta ||q_hat - q/|q|||.
Either one can learn its position/rotation balance instead (learn_weights,
Kendall 2017): L_x exp(-s_x) + s_x + L_q exp(-s_q) + s_q, with (s_x, s_q)
trained beside the model (`init_loss_params`).
Auxiliary heads add their own loss times config.loss.aux_weights[name].
"""

from __future__ import annotations

import jax.numpy as jnp
import ml_collections

from posejax import geometry

TARGETS = {"euclidean": "pose6", "posenet": "pose7"}


def target_kind(loss_config: ml_collections.ConfigDict) -> str:
  if loss_config.name not in TARGETS:
    raise ValueError(f"loss {loss_config.name!r} is not known; choose one of "
                     f"{', '.join(sorted(TARGETS))}")
  return TARGETS[loss_config.name]


def targets(labels, kind: str):
  """[N, 10] label rows -> the regression target of `kind`."""
  if kind == "pose6":
    return geometry.pose6_from_label(labels)
  return geometry.pose7_from_label(labels)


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


def pose6_residual(pred, target, wrap_angles: bool = True):
  r = pred - target
  if wrap_angles:
    r = jnp.concatenate([r[..., :3], geometry.wrap_deg(r[..., 3:])], axis=-1)
  return r


def euclidean(pred, target, w=(1.0,) * 6, kind: str = "squared",
              wrap_angles: bool = True):
  """The paper's loss; also returns its position and angle parts."""
  r = pose6_residual(pred, target, wrap_angles) * jnp.asarray(w, pred.dtype)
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


def head_loss(pred, target, loss_config, loss_params):
  if loss_config.name == "euclidean":
    loss, lx, lq = euclidean(pred, target, tuple(loss_config.w),
                             loss_config.kind, loss_config.wrap_angles)
  else:
    loss, lx, lq = posenet(pred, target, loss_config.beta, loss_config.kind)
  if loss_params:
    sx, sq = loss_params["s_x"], loss_params["s_q"]
    loss = lx * jnp.exp(-sx) + sx + lq * jnp.exp(-sq) + sq
  return loss


def total_loss(pose, extras, labels, loss_config, loss_params=None):
  """Weighted sum over the main head (weight 1) and the aux heads by key.

  Returns (loss, {"loss/<head>": ...}). A head named in aux_weights that the
  model does not have is an error, so a misspelt key cannot silently drop
  a head.
  """
  target = targets(labels, target_kind(loss_config))
  main = head_loss(pose, target, loss_config, loss_params)
  parts = {"main": main}
  total = main
  for name, weight in dict(loss_config.aux_weights).items():
    if weight == 0:
      continue
    if name not in extras:
      raise KeyError(f"config.loss.aux_weights names head {name!r} but the "
                     f"model returns {sorted(k for k in extras if k != 'pre_logits')}")
    parts[name] = head_loss(extras[name], target, loss_config, loss_params)
    total = total + weight * parts[name]
  return total, parts


def pose_errors(pred, labels, kind: str):
  """Position error (m) and geodesic rotation error (deg) per image."""
  if kind == "pose6":
    r_pred = geometry.matrix_from_euler(pred[:, 3:6])
  else:
    r_pred = jnp.swapaxes(geometry.matrix_from_quat(pred[:, 3:7]), -1, -2)
  r_true, p_true = geometry.pose_from_label(labels)
  return (geometry.position_error_m(pred[:, :3], p_true),
          geometry.rotation_error_deg(r_pred, r_true))
