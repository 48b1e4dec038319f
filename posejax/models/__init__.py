"""Pose regressors by name (config.model.name), big_vision style.

Every family's top module is `Model`; `Model(...)(images, train)` returns
(pose, extras): extras holds the auxiliary heads' poses by name ("aux1",
"aux2"), which the loss weights by key, and "pre_logits" (the features the
pose head reads, for comparing against torchvision).
"""

from __future__ import annotations

import importlib

import jax
import ml_collections
import numpy as np

from posejax import geometry
from posejax.models import layers

FAMILIES = {"caffenet": "caffenet", "googlenet": "googlenet", "vgg16": "vgg",
            "posenet": "posenet", "efficientnet_lite0": "efficientnet"}
# How many numbers each target kind has (geometry owns the kinds).
TARGET_WIDTH = geometry.TARGET_WIDTH


def get_model_cls(name: str):
  if name not in FAMILIES:
    raise ValueError(f"model {name!r} is not known; choose one of "
                     f"{', '.join(sorted(FAMILIES))}")
  return importlib.import_module(f"posejax.models.{FAMILIES[name]}").Model


def build(model_config: ml_collections.ConfigDict, target: str,
          ops: layers.Ops = layers.PLAIN):
  """The Flax module for config.model and the loss's target kind, its
  layers in the forms `ops` (a backends.Backend's; plain by default)."""
  cls = get_model_cls(model_config.name)
  kwargs = {"ops": ops}
  pool = model_config.get("pool", 1)  # workdirs from before have none
  if pool != 1:
    if not hasattr(cls, "pool"):
      raise ValueError(f"model.pool={pool} applies to googlenet and posenet "
                       f"only; {model_config.name}'s FCs already read a "
                       "spatial map")
    kwargs["pool"] = pool
  if model_config.get("coords", False):
    if not hasattr(cls, "coords"):
      raise ValueError(f"model.coords applies to googlenet only, not "
                       f"{model_config.name}")
    kwargs["coords"] = True
  # With anchors, each head also gives one logit per anchor
  # (posejax.training.anchors), position's then rotation's.
  num_outputs = TARGET_WIDTH[target]
  for field in ("anchors", "rotation_anchors"):
    k = model_config.get(field, 0)  # workdirs from before have neither
    if k < 0:
      raise ValueError(f"model.{field} must be >= 0 (0 regresses the pose "
                       f"directly), got {k}")
    num_outputs += k
  return cls(num_outputs=num_outputs, width=model_config.width,
             head_dim=model_config.head_dim, dropout=model_config.dropout,
             variant=model_config.variant,
             # Workdirs written before the option existed have no norm.
             norm=model_config.get("norm", "none"), **kwargs)


def decode_outputs(pose, extras, shift, scale, anchors=()):
  """Every head's raw output -> its target in metres / degrees, and the
  anchor logits by head and set name ({} without anchors).

  With config.model.normalize_targets the heads regress (P - mean) / std of
  the train labels (shift, scale), so a freshly initialized head (outputs
  ~0) starts at the mean pose and every target dimension has unit scale;
  without it a head must grow weights to reach yaw = 180 by steps of the
  learning rate. anchors: the run's anchors.AnchorSet's (config.model.anchors,
  rotation_anchors). A head's outputs after the target are each set's K
  logits in turn, and the set's dimensions are their softmax-weighted
  centre plus the regressed offset, in the same units.
  """
  heads = {"main": pose, **{k: v for k, v in extras.items()
                            if k != "pre_logits"}}
  placed = []  # (name, dims, centres in the heads' units, like the offsets)
  for s in anchors:
    dims = np.asarray(s.dims)
    c = s.centres if shift is None else (s.centres - shift[dims]) / scale[dims]
    placed.append((s.name, dims, c))
  num_logits = sum(len(c) for _, _, c in placed)
  out, logits = {}, {}
  for head, v in heads.items():
    if placed:
      start = v.shape[1] - num_logits
      v, head_logits = v[:, :start], {}
      for name, dims, c in placed:
        set_logits = heads[head][:, start:start + len(c)]
        start += len(c)
        v = v.at[:, dims].add(jax.nn.softmax(set_logits, axis=-1)
                              @ c.astype(v.dtype))
        head_logits[name] = set_logits
      logits[head] = head_logits
    out[head] = v if shift is None else v * scale + shift
  pose = out.pop("main")
  if "pre_logits" in extras:
    out["pre_logits"] = extras["pre_logits"]
  return pose, out, logits
