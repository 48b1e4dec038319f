"""Training and evaluation data: grain MapDatasets over memory-mapped shards.

The training stream is a pure function of (seed, batch index): each source
is shuffled per epoch by grain (a fresh permutation each pass), mixed
(GoogLePose-dagger: real train frames and synthesized photos at
config.data.real_fraction) and batched; with several processes each
reads its own contiguous rows of every global batch (`ProcessRows`), so the
global batch they assemble is row for row the one a single process reads. So the iterator state is one integer, the next batch index, which
the checkpoint stores beside the model and which resumes the stream exactly.

Preprocessing is the paper's: centre crop to config.data.crop (224 in the
paper), per-channel mean subtraction with the train set's mean (computed
once, stored in the workdir as mean.json, reused on resume and by
inference), no mirroring; config.data.mean, where a config sets it, takes
its place with the mean a pretrained backbone was trained on
(EfficientNet-Lite's 127). config.data.std divides afterwards
(torchvision's ImageNet weights expect it; 1 = Caffe's plain mean
subtraction). Optional
photometric jitter (config.data.photometric > 0) changes brightness,
contrast and colour balance per image, seeded by the image's stream index.
Optional turns (config.data.rotate_deg) show each train photo as its camera
would see it turned about its own centre, with the label turned to match:
exact for a pinhole, so it adds orientations at every position without
label noise (a shifted crop would be a pan whose label did not move).
"""

from __future__ import annotations

import json
import pathlib

import grain
import numpy as np

from posejax import atomic
from posejax import geometry
from posejax import shards
from posejax.training import anchors
from posejax.training.preprocessing import (DataError, center_crop,
                                           net_side, normalize, photometric,
                                           resize_square, turned_crop)


def real_dir(config) -> pathlib.Path:
  return pathlib.Path(config.scene_dir) / "shards"


def synth_dir(config) -> pathlib.Path | None:
  if not config.synth_name:
    return None
  return pathlib.Path(config.scene_dir) / "synth" / config.synth_name


def _open(root: pathlib.Path, split: str) -> shards.ShardedSplit:
  try:
    return shards.ShardedSplit(root, split)
  except shards.ShardError as e:
    raise DataError(str(e)) from None


def train_sources(config) -> dict[str, shards.ShardedSplit]:
  """{"real": ..., "synth": ...}: the train splits this run reads."""
  scene = pathlib.Path(config.scene_dir)
  if not scene.is_dir():
    raise DataError(f"{scene}: no such directory: config.scene_dir must be a "
                    "scene made by python -m posejax.prepare")
  sources = {}
  frac = config.data.real_fraction
  sdir = synth_dir(config)
  if sdir is None or frac != 0 or config.data.get("real_tail_steps", 0):
    try:
      sources["real"] = shards.every_kth(_open(real_dir(config), "train"),
                                         config.data.get("real_every", 1))
    except shards.ShardError as e:
      raise DataError(f"data.real_every: {e}") from None
  if sdir is not None and frac != 1:
    sources["synth"] = _open(sdir, "train")
  if not sources:
    raise DataError("config reads no training data (synth_name='' needs "
                    "data.real_fraction != 0)")
  return sources


def eval_sources(config) -> dict[str, shards.ShardedSplit]:
  """testA (real held-out frames) and testB (synthesized) where they exist."""
  out = {}
  if (real_dir(config) / "manifest.json").exists():
    m = shards.read_manifest(real_dir(config))
    if "testA" in m["splits"]:
      out["testA"] = _open(real_dir(config), "testA")
  sdir = synth_dir(config)
  if sdir is not None and (sdir / "manifest.json").exists():
    if "testB" in shards.read_manifest(sdir)["splits"]:
      out["testB"] = _open(sdir, "testB")
  return out


class _Tail:
  """Elements [0, switch) from `head`, the rest from `tail` (its own order)."""

  def __init__(self, head, tail, switch: int):
    self.head, self.tail, self.switch = head, tail, switch

  def __len__(self):
    return len(self.head)

  def __getitem__(self, i):
    return self.head[i] if i < self.switch else self.tail[i - self.switch]


class _Pooled:
  """Several splits as one sequence (real_fraction = -1: natural proportion)."""

  def __init__(self, splits):
    self.splits = list(splits)
    self.starts = np.cumsum([0] + [len(s) for s in self.splits])

  def __len__(self):
    return int(self.starts[-1])

  def __getitem__(self, i):
    k = int(np.searchsorted(self.starts, i, side="right") - 1)
    return self.splits[k][i - int(self.starts[k])]


def channel_mean(splits, max_images: int = 2000) -> list[float]:
  """Per-channel mean (0-255) over evenly spaced images of the train splits."""
  total, count = np.zeros(3), 0
  for split in splits:
    n = len(split)
    take = np.unique(np.linspace(0, n - 1, min(n, max_images)).astype(int))
    for i in take:
      img = split[int(i)]["image"]
      total += img.reshape(-1, 3).astype(np.float64).sum(0)
      count += img.shape[0] * img.shape[1]
  return (total / count).tolist()


def train_targets(splits, kind: str) -> np.ndarray:
  """[N, TARGET_WIDTH[kind]] regression targets of every train label."""
  from posejax.training import losses  # pylint: disable=g-import-not-at-top
  return np.concatenate([losses.targets(s.all_poses().astype(np.float64),
                                        kind) for s in splits])


def target_stats(targets: np.ndarray, floor: float = 1e-2):
  """Mean and std of the regression targets over the train labels.

  The std is floored so a dimension that never varies (a camera carried at
  one height) does not blow up the standardized target.
  """
  return targets.mean(0).tolist(), np.maximum(targets.std(0), floor).tolist()


def load_or_compute_stats(workdir: pathlib.Path, sources, kind: str,
                          model_config=None, image_mean=()) -> dict:
  """The run's statistics, from workdir/mean.json or computed and stored:
  {"mean": per-channel image mean, "target_mean", "target_std"}, and the
  anchors config.model asks for (anchors.fit_sets: "anchors", the k-means
  centres of the train positions in metres; "rotation_anchors", of the
  target's unitless rotation part). image_mean (config.data.mean), if
  given, is stored as "mean" in place of the train set's, so inference,
  which reads mean.json, subtracts it too."""
  path = pathlib.Path(workdir) / "mean.json"
  image_mean = [float(v) for v in image_mean]
  wanted = anchors.counts(model_config) if model_config is not None else {}
  if path.exists():
    try:
      stats = atomic.checked(json.loads(path.read_text()), path)
      if not isinstance(stats, dict) or "mean" not in stats:
        raise ValueError("not a statistics object")
    except (ValueError, UnicodeDecodeError) as e:
      raise DataError(f"{path}: unreadable ({e}); it is computed from the "
                      "train shards when missing: delete it, or use a new "
                      "--workdir") from None
    for name, k in wanted.items():
      have = len(stats.get(anchors.FIELDS[name], ()))
      if have != k:
        raise DataError(f"{path} holds {have} {name} anchors, config.model."
                        f"{anchors.FIELDS[name]} is {k}: use a new --workdir")
    if image_mean and stats["mean"] != image_mean:
      raise DataError(f"{path} holds mean {stats['mean']}, config.data.mean "
                      f"is {image_mean}: use a new --workdir")
    return stats
  splits = list(sources.values())
  t = train_targets(splits, kind)
  t_mean, t_std = target_stats(t)
  stats = {"mean": image_mean or channel_mean(splits), "target_mean": t_mean,
           "target_std": t_std, "target": kind,
           "sources": {k: str(v.root) for k, v in sources.items()}}
  if wanted:
    stats.update(anchors.fit_sets(t, kind, model_config))
  shards.write_json_atomic(path, atomic.with_checksum(stats))
  return stats


def shard_intrinsics(sources) -> np.ndarray:
  """The one 3x3 K of the train splits' photos (their manifests' camera).

  Real frames and synthesized photos share the scene's shard camera; a
  turn is exact only with the K the photo was taken with, so splits that
  disagree are an error, not an average.
  """
  ks = {}
  for split in sources.values():
    cam = split.manifest.get("camera")
    if not cam:
      raise DataError(f"{split.root}/manifest.json has no camera: "
                      "data.rotate_deg needs the photos' intrinsics")
    ks[str(split.root)] = np.array([[cam["fx"], 0, cam["cx"]],
                                    [0, cam["fy"], cam["cy"]], [0, 0, 1]])
  first = next(iter(ks.values()))
  for root, kk in ks.items():
    if not np.allclose(kk, first, rtol=1e-6):
      raise DataError(f"{root}: camera {kk.tolist()} differs from "
                      f"{next(iter(ks))}'s {first.tolist()}; data.rotate_deg "
                      "needs one camera for all train photos")
  return first


def train_dataset(config, sources, mean, process_index: int = 0,
                  process_count: int = 1,
                  total_steps: int = 0) -> grain.MapDataset:
  """Batches {"image": float32 [B, side, side, 3], "pose": [B, 10]} by index
  (side: net_side, the crop unless data.input_size resizes it).

  B is this process's share of config.batch_size. Index b is batch b of the
  run, whatever process or restart reads it. With data.real_tail_steps = N,
  batches total_steps - N onwards hold real train frames only (a fine-tune
  on the real frames after training on the mix).
  """
  seed = config.seed
  frac = config.data.real_fraction
  tail_steps = config.data.get("real_tail_steps", 0)
  head = {k: v for k, v in sources.items() if k != "real" or frac != 0}
  if frac == -1 or len(head) == 1:
    ds = grain.MapDataset.source(_Pooled(head.values()))
    ds = ds.shuffle(seed=seed).repeat()
  elif 0 < frac < 1:
    parts = [grain.MapDataset.source(sources[k]).shuffle(seed=seed + i).repeat()
             for i, k in enumerate(("real", "synth"))]
    ds = grain.MapDataset.mix(parts, weights=[frac, 1.0 - frac])
  else:
    raise DataError(f"data.real_fraction={frac}: use -1 (pool), 0 (synth "
                    "only), 1 (real only) or a fraction in (0, 1)")
  if tail_steps:
    if not 0 < tail_steps <= total_steps:
      raise DataError(f"data.real_tail_steps={tail_steps} must be in "
                      f"(0, total steps = {total_steps}]")
    if frac == 1 or "synth" not in sources:
      raise DataError("data.real_tail_steps needs synthesized photos in the "
                      "head of the run (synth_name set, real_fraction < 1)")
    tail = grain.MapDataset.source(sources["real"]).shuffle(
        seed=seed + 17).repeat()
    # The switch is in elements, so batch total_steps - N is the first
    # all-real batch whatever the process count (ProcessRows cuts after).
    ds = grain.MapDataset.source(
        _Tail(ds, tail, (total_steps - tail_steps) * config.batch_size))
  crop, std = config.data.crop, tuple(config.data.std)
  side = net_side(config)
  strength = config.data.photometric
  turn_max = np.asarray(config.data.rotate_deg, np.float64)
  k = shard_intrinsics(sources) if turn_max.any() else None

  def prep(index, record):
    pose = np.asarray(record["pose"], np.float64)
    if k is not None:  # seeded by the global stream index, as below
      turn = geometry.camera_turn(np.random.default_rng(
          [seed, 11, index]).uniform(-turn_max, turn_max))
      image = turned_crop(record["image"], k, turn, crop)
      pose = geometry.turn_label(pose, turn)
    else:
      image = center_crop(record["image"], crop)
    if strength > 0:  # seeded by the global stream index: any process count
      rng = np.random.default_rng([seed, 7, index])
      image = photometric(image, strength, rng)
    if side != crop:
      image = resize_square(image, side)
    return {"image": normalize(image, mean, std),
            "pose": pose.astype(np.float32)}

  ds = ds.map_with_index(prep)
  if config.batch_size % process_count:
    raise DataError(f"batch_size {config.batch_size} does not split over "
                    f"{process_count} processes")
  local = config.batch_size // process_count
  if process_count > 1:
    ds = ProcessRows(ds, config.batch_size, process_index, process_count)
  return ds.batch(local, drop_remainder=True)


class ProcessRows(grain.MapDataset):
  """Process p's rows [p*b, (p+1)*b) of each global batch of B = b*count.

  Local index j is row j % b of local batch j // b, so batch i of this
  dataset is process p's slice of global batch i; a strided cut
  (ds[p::count]) would give the same rows in another order, and the
  micro-batches and dropout masks would differ from a 1-process run.
  """

  def __init__(self, parent: grain.MapDataset, global_batch: int,
               process_index: int, process_count: int):
    super().__init__(parent)
    self._b = global_batch // process_count
    self._global, self._offset = global_batch, process_index * self._b
    self._length = len(parent) // global_batch * self._b

  def __len__(self) -> int:
    return self._length

  def __str__(self) -> str:
    return f"ProcessRows(offset={self._offset}, rows={self._b})"

  def __getitem__(self, index):
    if isinstance(index, slice):
      return self.slice(index)
    batch, row = divmod(index, self._b)
    return self._parent[batch * self._global + self._offset + row]


def iterate(ds: grain.MapDataset, start: int, num_threads: int):
  """Batches start, start+1, ... with grain's threaded prefetch."""
  options = grain.ReadOptions(num_threads=num_threads,
                              prefetch_buffer_size=max(2, 2 * num_threads))
  return iter(ds[start:].to_iter_dataset(options))


def eval_batches(split: shards.ShardedSplit, batch: int):
  """(uint8 images, label rows) of a split in order, `batch` at a time."""
  n = len(split)
  for start in range(0, n, batch):
    records = [split[i] for i in range(start, min(n, start + batch))]
    yield (np.stack([r["image"] for r in records]),
           np.stack([r["pose"] for r in records]))
