"""Nearest-neighbour retrieval: the baseline that learns nothing.

Each image becomes a 32x32 grey thumbnail, zero mean and unit norm; a query
takes the label row of the database image with the highest cosine
similarity. Against the real train frames it measures how much of testA is
interpolation along the walk; against the synthesized train photos, how much
position the photos carry that transfers to real frames. A trained model that
does not beat the retrieval on its own training images has learned less than
a lookup table.

    python -m posejax.evaluate --retrieval real --scene_dir D --workdir W
    python -m posejax.evaluate --retrieval synth --synth_name demo --scene_dir D --workdir W
    python -m posejax.evaluate --retrieval real --every 4 ...  (every 4th frame)
"""

from __future__ import annotations

import pathlib

import ml_collections
import numpy as np

from posejax import shards
from posejax.scene import scene_dir as sd

THUMB = 32
DATABASES = ("real", "synth")


class RetrievalError(ValueError):
  """A database that cannot be built."""


def thumbnails(images: np.ndarray, size: int = THUMB) -> np.ndarray:
  """uint8 [N, S, S, 3] -> float32 [N, size*size] grey, zero mean, unit norm.

  Box-averaged (each thumbnail pixel the mean of its block), so the shard
  size need not be a multiple of `size`: blocks are cut at rounded edges.
  """
  images = np.asarray(images)
  if images.ndim != 4 or images.shape[-1] != 3:
    raise ValueError(f"images must be [N, H, W, 3], got {images.shape}")
  # float64: the block sums come from cumulative sums over the whole image.
  grey = images.astype(np.float64) @ np.asarray([0.299, 0.587, 0.114])
  h, w = grey.shape[1:]
  ys = np.linspace(0, h, size + 1).round().astype(int)
  xs = np.linspace(0, w, size + 1).round().astype(int)
  # Sum over blocks through cumulative sums: one pass whatever the size.
  c = np.pad(grey.cumsum(1).cumsum(2), ((0, 0), (1, 0), (1, 0)))
  block = (c[:, ys[1:]][:, :, xs[1:]] - c[:, ys[:-1]][:, :, xs[1:]]
           - c[:, ys[1:]][:, :, xs[:-1]] + c[:, ys[:-1]][:, :, xs[:-1]])
  t = (block / np.outer(np.diff(ys), np.diff(xs))).reshape(len(images), -1)
  t -= t.mean(1, keepdims=True)
  norm = np.linalg.norm(t, axis=1, keepdims=True)
  return (t / np.maximum(norm, 1e-6)).astype(np.float32)


def database_dir(scene_dir, database: str, synth_name: str) -> pathlib.Path:
  scene_dir = pathlib.Path(scene_dir)
  if database == "real":
    return scene_dir / "shards"
  if database == "synth":
    return scene_dir / "synth" / synth_name
  raise RetrievalError(f"retrieval database {database!r}: use one of "
                       f"{', '.join(DATABASES)}")


class Predictor:
  """Callable like inference.Predictor: uint8 images -> [N, 10] label rows.

  `config` carries what posejax.evaluate resolves splits with (scene_dir,
  synth_name, preset) and names the method (model.name).
  """

  def __init__(self, scene_dir, database: str = "real", synth_name: str = "",
               preset: str = "demo", chunk: int = 500, every: int = 1):
    synth_name = sd.synth_name(synth_name, preset)
    root = database_dir(scene_dir, database, synth_name)
    try:
      data = shards.every_kth(shards.ShardedSplit(root, "train"), every)
    except shards.ShardError as e:
      raise RetrievalError(f"retrieval database {database}: {e}") from None
    n = len(data)
    if n == 0:
      raise RetrievalError(f"{root}: the train split holds no images")
    self.database = np.concatenate([
        thumbnails(np.stack([data[i]["image"] for i in
                             range(s, min(n, s + chunk))]))
        for s in range(0, n, chunk)])
    self.rows = data.all_poses().astype(np.float64)
    self.names = data.all_names()
    self.batch_size = 64
    self.step = None
    self.num_params = int(self.database.size)  # what the lookup stores
    self.config = ml_collections.ConfigDict({
        "scene_dir": str(scene_dir), "preset": preset,
        "synth_name": synth_name if database == "synth" else "",
        "model": {"name": f"retrieval_{database}"},
        "retrieval": {"database": database, "root": str(root),
                      "thumbnail": THUMB, "size": n, "every": every}})

  def write_config(self, workdir) -> None:
    """workdir/config.json, as a trained run's workdir has one."""
    workdir = pathlib.Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    shards.write_json_atomic(workdir / "config.json", self.config.to_dict())

  def nearest(self, images) -> np.ndarray:
    """Index of each image's nearest database image (cosine similarity)."""
    return np.argmax(thumbnails(images) @ self.database.T, axis=1)

  def __call__(self, images) -> np.ndarray:
    return self.rows[self.nearest(images)]
