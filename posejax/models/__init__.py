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

from posejax import geometry

FAMILIES = {"caffenet": "caffenet", "googlenet": "googlenet", "vgg16": "vgg",
            "posenet": "posenet"}
# How many numbers each target kind has (geometry owns the kinds).
TARGET_WIDTH = geometry.TARGET_WIDTH


def get_model_cls(name: str):
  if name not in FAMILIES:
    raise ValueError(f"model {name!r} is not known; choose one of "
                     f"{', '.join(sorted(FAMILIES))}")
  return importlib.import_module(f"posejax.models.{FAMILIES[name]}").Model


def build(model_config: ml_collections.ConfigDict, target: str):
  """The Flax module for config.model and the loss's target kind."""
  cls = get_model_cls(model_config.name)
  kwargs = {}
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
  # (posejax.training.anchors).
  num_anchors = model_config.get("anchors", 0)
  if num_anchors < 0:
    raise ValueError(f"model.anchors must be >= 0 (0 regresses position), "
                     f"got {num_anchors}")
  num_outputs = TARGET_WIDTH[target] + num_anchors
  return cls(num_outputs=num_outputs, width=model_config.width,
             head_dim=model_config.head_dim, dropout=model_config.dropout,
             variant=model_config.variant,
             # Workdirs written before the option existed have no norm.
             norm=model_config.get("norm", "none"), **kwargs)


def decode_outputs(pose, extras, shift, scale, anchors=None):
  """Every head's raw output -> its target in metres / degrees, and the
  anchor logits by head name ({} without anchors).

  With config.model.normalize_targets the heads regress (P - mean) / std of
  the train labels (shift, scale), so a freshly initialized head (outputs
  ~0) starts at the mean pose and every target dimension has unit scale;
  without it a head must grow weights to reach yaw = 180 by steps of the
  learning rate. With anchors ([K, 3] metres, config.model.anchors) a head's
  last K outputs are the anchors' logits, and its position is their
  softmax-weighted mean plus the regressed offset, in the same units.
  """
  heads = {"main": pose, **{k: v for k, v in extras.items()
                            if k != "pre_logits"}}
  if anchors is not None:  # in the heads' units, like their offsets
    k = anchors.shape[0]
    a = anchors if shift is None else (anchors - shift[:3]) / scale[:3]
  out, logits = {}, {}
  for name, v in heads.items():
    if anchors is not None:
      v, logits[name] = v[:, :-k], v[:, -k:]
      soft = jax.nn.softmax(logits[name], axis=-1) @ a.astype(v.dtype)
      v = v.at[:, :3].add(soft)
    out[name] = v if shift is None else v * scale + shift
  pose = out.pop("main")
  if "pre_logits" in extras:
    out["pre_logits"] = extras["pre_logits"]
  return pose, out, logits
