"""Position as classes plus an offset: anchors over the train positions.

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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def fit(positions: np.ndarray, k: int, iterations: int = 50) -> np.ndarray:
  """[k, 3] k-means centres of `positions` [N, 3], deterministically.

  Farthest-point start (the point nearest the mean, then each next one the
  farthest from those taken), then Lloyd's steps; a centre that loses all
  its points keeps its place. With fewer distinct positions than k some
  centres repeat, which the classifier tolerates (their logits share the
  class).
  """
  p = np.asarray(positions, np.float64).reshape(-1, 3)
  if k < 1:
    raise ValueError(f"anchors: k must be >= 1, got {k}")
  if len(p) == 0:
    raise ValueError("anchors: no train positions to place them on")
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
  """Index of each position's nearest anchor (numpy or jax arrays)."""
  xp = jnp if isinstance(positions, jax.Array) else np
  d2 = xp.sum(xp.square(positions[:, None, :] - anchors[None, :, :]), axis=-1)
  return xp.argmin(d2, axis=1)


def cross_entropy(logits, positions, anchors):
  """Mean cross-entropy of [N, K] logits against each position's nearest
  anchor (metres)."""
  target = nearest(positions, anchors)
  log_p = jax.nn.log_softmax(logits, axis=-1)
  return -jnp.mean(jnp.take_along_axis(log_p, target[:, None], axis=1))


def from_stats(model_config, stats) -> np.ndarray | None:
  """The run's [K, 3] anchors (metres) for config.model.anchors = K, from
  its statistics (mean.json); None when it regresses position directly."""
  k = model_config.get("anchors", 0)  # workdirs from before have none
  if not k:
    return None
  if not stats or len(stats.get("anchors", ())) != k:
    raise ValueError(f"config.model.anchors={k} needs as many anchors in the "
                     "run's statistics (mean.json)")
  return np.asarray(stats["anchors"], np.float32)
