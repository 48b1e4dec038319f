"""A trained run as a pose predictor: `load(workdir)(images) -> label rows`.

    predictor = inference.load("runs/x")          # latest checkpoint
    rows = predictor(images_uint8)                # [N, S, S, 3] -> [N, 10]

Rows are geometry.LABEL_COLUMNS (x, y, z, qw, qx, qy, qz, pitch, yaw, roll)
in the world frame. The predictor applies the run's own centre crop and mean
(workdir/mean.json), so it takes shard images as they are stored. A 6-vector
model's rotation is geometry.matrix_from_euler of its angles; PoseNet's is
its normalized quaternion; both are re-expressed as full, consistent rows.
"""

from __future__ import annotations

import json
import pathlib

import jax
import numpy as np

from posejax import configlib, geometry, models
from posejax.training import anchors as anchors_lib
from posejax.training import input_pipeline, losses
from posejax.training.checkpointing import Checkpointer


def rows_from_prediction(pred: np.ndarray, kind: str) -> np.ndarray:
  """[N, TARGET_WIDTH[kind]] head outputs -> [N, 10] label rows."""
  r_wc, p = geometry.matrix_from_target(np.asarray(pred, np.float64), kind)
  return geometry.label_from_pose(r_wc, p)


class Predictor:
  """Callable: uint8 images [N, S, S, 3] -> float64 label rows [N, 10]."""

  def __init__(self, config, variables, stats: dict, step: int | None = None):
    """stats: the workdir's mean.json ({"mean", "target_mean", "target_std"},
    and the anchors config.model asks for)."""
    self.config = config
    self.step = step
    self.kind = losses.target_kind(config.loss)
    self.model = models.build(config.model, self.kind)
    self.variables = variables
    self.mean = np.asarray(stats["mean"], np.float32)
    self.std = np.asarray(tuple(config.data.std), np.float32)
    self.batch_size = int(config.eval.batch_size)
    self.num_params = int(sum(np.size(x) for x in
                              jax.tree.leaves(variables["params"])))
    shift, scale = (None, None)
    # Workdirs written before the option existed regressed raw units.
    if config.model.get("normalize_targets", False):
      shift = np.asarray(stats["target_mean"], np.float32)
      scale = np.asarray(stats["target_std"], np.float32)
    anchors = anchors_lib.from_stats(config.model, stats, self.kind)
    self._apply = jax.jit(lambda v, x: models.decode_outputs(
        *self.model.apply(v, x, train=False), shift, scale, anchors)[0])

  def predict_raw(self, images) -> np.ndarray:
    """The model's own output ([N, 6] or [N, 7]) for uint8 images."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
      raise ValueError(f"images must be uint8 [N, S, S, 3], got "
                       f"{images.dtype} {images.shape}")
    crop = self.config.data.crop
    side = input_pipeline.net_side(self.config)
    out = []
    for start in range(0, len(images), self.batch_size):
      chunk = images[start:start + self.batch_size]
      n = len(chunk)
      x = input_pipeline.center_crop(chunk, crop)
      if side != crop:
        x = input_pipeline.resize_square(x, side)
      x = input_pipeline.normalize(x, self.mean, self.std)
      if n < self.batch_size:  # one compiled shape for every call
        x = np.concatenate([x, np.zeros((self.batch_size - n,) + x.shape[1:],
                                        x.dtype)])
      out.append(np.asarray(self._apply(self.variables, x))[:n])
    if not out:
      return np.zeros((0, models.TARGET_WIDTH[self.kind]), np.float32)
    return np.concatenate(out)

  def __call__(self, images) -> np.ndarray:
    return rows_from_prediction(self.predict_raw(images), self.kind)


def load(workdir, step: int | None = None) -> Predictor:
  """The run in `workdir` at `step` (default: its latest checkpoint)."""
  workdir = pathlib.Path(workdir)
  for name in ("config.json", "mean.json"):
    if not (workdir / name).exists():
      raise FileNotFoundError(f"{workdir / name} does not exist: not a "
                              "posejax.train workdir")
  config = configlib.from_json_file(workdir / "config.json")
  stats = json.loads((workdir / "mean.json").read_text())
  ckpt = Checkpointer(workdir / "checkpoints", read_only=True)
  try:
    variables, step = ckpt.restore_variables(step)
  finally:
    ckpt.close()
  return Predictor(config, variables, stats, step)


class WorkdirError(ValueError):
  """A workdir the CLIs cannot predict from; the message names it."""


def load_workdir(workdir, step: int | None = None) -> Predictor:
  """load() for the CLIs: every failure is a WorkdirError naming the workdir."""
  workdir = pathlib.Path(workdir)
  if not (workdir / "config.json").exists():
    raise WorkdirError(f"{workdir}: no config.json; not a training workdir")
  try:
    return load(workdir, step=step)
  except Exception as e:  # pylint: disable=broad-except
    raise WorkdirError(f"{workdir}: cannot load a trained model: {e}") from e
