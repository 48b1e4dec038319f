"""Position (and heading) as classes plus an offset: anchors over the
train labels.

With config.model.anchors = K > 0 every head regresses its usual target and
K more numbers, the logits of K anchors: the k-means centres of the train
labels' positions (metres, stored in workdir/mean.json beside the target
statistics). The head's position is the softmax-weighted mean of the anchors
plus its regressed offset (models.decode_outputs), so it starts at the
anchors' mean and the whole decode is differentiable; the loss adds the
cross-entropy of the logits against each label's nearest anchor
(config.loss.anchor_weight). Why: a nearest neighbour on 32 x 32 pixels of
the synthesized photos beat every regressor on testsetA (docs/training.md),
and a classifier over places is the sample-efficient, retrieval-like target
(PlaNet, Weyand et al. 2016) that regression from a global feature is not.

Anchors come from the positions alone, so they work for any capture: on a
sampler's grid they land on its nodes, on a walk they spread along it.

config.model.rotation_anchors = K does the same for the rotation's unitless
part, the target's own (geometry.TARGET_NAMES): yaw's (sin, cos) for
loss.rotation "yaw_sincos", the quaternion for PoseNet's loss. Its K centres
are the k-means of those target dimensions over the train labels; the head
adds the softmax-weighted centre to its regressed (sin, cos) or quaternion,
which geometry then reads as an angle (atan2) or normalizes. Why: a walk
that looks out from a square's centre turns through the whole circle, and
there both regressors missed yaw by ~6 deg where the nearest real frame was
2.6 deg off (docs/training.md, "Heading anchors").
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from posejax import geometry


def fit(positions: np.ndarray, k: int, iterations: int = 50) -> np.ndarray:
  """[k, D] k-means centres of `positions` [N, D] (D = 3 for positions),
  deterministically.

  Farthest-point start (the point nearest the mean, then each next one the
  farthest from those taken), then Lloyd's steps; a centre that loses all
  its points keeps its place. With fewer distinct positions than k some
  centres repeat, which the classifier tolerates (their logits share the
  class).
  """
  p = np.asarray(positions, np.float64)
  if k < 1:
    raise ValueError(f"anchors: k must be >= 1, got {k}")
  if p.ndim != 2 or len(p) == 0:
    raise ValueError(f"anchors: no train positions to place them on (got an "
                     f"array of shape {p.shape}, want [N, D])")
  first = int(np.argmin(np.sum(np.square(p - p.mean(0)), axis=1)))
  centres = [p[first]]
  d2 = np.sum(np.square(p - p[first]), axis=1)
  for _ in range(1, k):
    i = int(np.argmax(d2))
    centres.append(p[i])
    d2 = np.minimum(d2, np.sum(np.square(p - p[i]), axis=1))
  c = np.stack(centres)
  for _ in range(iterations):
    assign = nearest(p, c)
    new = c.copy()
    for j in range(k):
      members = p[assign == j]
      if len(members):
        new[j] = members.mean(0)
    if np.allclose(new, c):
      break
    c = new
  return c


def nearest(positions, anchors):
  """Index of each point's nearest anchor, [N, D] against [K, D] (numpy or
  jax arrays)."""
  xp = jnp if isinstance(positions, jax.Array) else np
  d2 = xp.sum(xp.square(positions[:, None, :] - anchors[None, :, :]), axis=-1)
  return xp.argmin(d2, axis=1)


def cross_entropy(logits, positions, anchors):
  """Mean cross-entropy of [N, K] logits against each point's nearest
  anchor (in the anchors' units)."""
  target = nearest(positions, anchors)
  log_p = jax.nn.log_softmax(logits, axis=-1)
  return -jnp.mean(jnp.take_along_axis(log_p, target[:, None], axis=1))


@dataclasses.dataclass(frozen=True)
class AnchorSet:
  """K anchors over some target dimensions, in the target's own units."""
  name: str                  # "position" or "rotation"
  dims: tuple[int, ...]      # the target dimensions they place
  centres: np.ndarray        # [K, len(dims)] float32

  @property
  def loss_suffix(self) -> str:
    # "<head>_anchor" for position, as logged since the anchors came.
    return "anchor" if self.name == "position" else f"{self.name}_anchor"


def rotation_dims(target_kind: str) -> tuple[int, ...]:
  """The unitless rotation dimensions of a target kind: yaw's (sin, cos) or
  the quaternion. The Euler target has none (its angles are degrees)."""
  angles = geometry.TARGET_ANGLE_DIMS[target_kind]
  return tuple(i for i in range(3, geometry.TARGET_WIDTH[target_kind])
               if i not in angles)


# Each set's name and its field, the same in config.model and in mean.json,
# in the order their logits follow the target in a head's output.
FIELDS = {"position": "anchors", "rotation": "rotation_anchors"}


def _dims(name: str, target_kind: str) -> tuple[int, ...]:
  dims = (0, 1, 2) if name == "position" else rotation_dims(target_kind)
  if not dims:
    raise ValueError(f"config.model.rotation_anchors: the {target_kind} "
                     "target has no unitless rotation part; use loss.rotation "
                     "yaw_sincos, or PoseNet's loss")
  return dims


def counts(model_config) -> dict[str, int]:
  """{set name: K} for the anchor sets config.model asks for."""
  # Workdirs from before either option have neither.
  return {name: int(model_config.get(field, 0))
          for name, field in FIELDS.items() if model_config.get(field, 0)}


def fit_sets(targets: np.ndarray, target_kind: str,
             model_config) -> dict[str, list]:
  """{mean.json field: centres as lists} of every set config.model asks
  for, fitted on the train targets [N, TARGET_WIDTH[target_kind]]."""
  return {FIELDS[name]: fit(targets[:, list(_dims(name, target_kind))],
                            k).tolist()
          for name, k in counts(model_config).items()}


def from_stats(model_config, stats, target_kind: str
               ) -> tuple[AnchorSet, ...]:
  """The run's anchor sets for config.model.anchors / rotation_anchors,
  from its statistics (mean.json); () when it regresses the pose directly."""
  out = []
  for name, k in counts(model_config).items():
    field = FIELDS[name]
    if not stats or len(stats.get(field, ())) != k:
      raise ValueError(f"config.model.{field}={k} needs as many anchors in "
                       "the run's statistics (mean.json)")
    out.append(AnchorSet(name, _dims(name, target_kind),
                         np.asarray(stats[field], np.float32)))
  return tuple(out)
