"""Pose regressors by name (config.model.name), big_vision style.

Every family's top module is `Model`; `Model(...)(images, train)` returns
(pose, extras): extras holds the auxiliary heads' poses by name ("aux1",
"aux2"), which the loss weights by key, and "pre_logits" (the features the
pose head reads, for comparing against torchvision).
"""

from __future__ import annotations

import importlib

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
  return cls(num_outputs=TARGET_WIDTH[target], width=model_config.width,
             head_dim=model_config.head_dim, dropout=model_config.dropout,
             variant=model_config.variant,
             # Workdirs written before the option existed have no norm.
             norm=model_config.get("norm", "none"), **kwargs)


def scale_outputs(pose, extras, shift, scale):
  """Maps every head's output from standardized units to metres / degrees.

  With config.model.normalize_targets the heads regress (P - mean) / std of
  the train labels, so a freshly initialized head (outputs ~0) starts at the
  mean pose and every target dimension has unit scale; without it a head
  must grow weights to reach yaw = 180 by steps of the learning rate.
  """
  if shift is None:
    return pose, extras
  out = {k: (v * scale + shift if k != "pre_logits" else v)
         for k, v in extras.items()}
  return pose * scale + shift, out
