"""Shards: labelled photos as memory-mappable .npy files (docs/formats.md).

A shard directory holds, per split, numbered shards of three arrays:

    <dir>/<split>/<index:05d>.images.npy   uint8  [n, H, W, 3]
    <dir>/<split>/<index:05d>.poses.npy    float32 [n, 10]  geometry.LABEL_COLUMNS
    <dir>/<split>/<index:05d>.names.npy    unicode [n]      stable image ids
    <dir>/<split>/<index:05d>.json         count + sha256 of each file

The per-shard JSON is written last, by rename, so a shard is complete exactly
when its JSON exists: a killed writer leaves only temporary files of its own
process (posejax.atomic), which a rerun sweeps. `manifest.json` is assembled from the shard JSONs once every
shard of every split is there; readers only trust the manifest.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import sys
from typing import Any, Iterable

import numpy as np

from posejax import atomic

FORMAT = "posejax-shards/1"
POSE_WIDTH = 10  # x, y, z, qw, qx, qy, qz, pitch, yaw, roll
_ARRAYS = ("images", "poses", "names")


class ShardError(ValueError):
  """A shard directory that is missing, incomplete or corrupt."""


def file_sha256(path: pathlib.Path) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 22), b""):
      h.update(block)
  return h.hexdigest()


def write_json_atomic(path: pathlib.Path, data: Any) -> None:
  """Writes JSON to a temporary name, then renames it into place."""
  atomic.write_text(path, json.dumps(data, indent=2, sort_keys=True,
                                     default=str))


def shard_stem(root: pathlib.Path, split: str, index: int) -> pathlib.Path:
  return pathlib.Path(root) / split / f"{index:05d}"


def shard_done(root: pathlib.Path, split: str, index: int) -> bool:
  """True when the shard is complete and intact, checked in full.

  This is where a rerun first trusts a shard written before it, so the
  record must parse and every file match its size and checksum; a shard
  that does not is reported (one line naming the file) and redone.
  """
  path = shard_stem(root, split, index).with_suffix(".json")
  if not path.exists():
    return False
  try:
    record = json.loads(path.read_text())
    for key in _ARRAYS:
      _check_file(atomic.inside(pathlib.Path(root) / split,
                                record["files"][key], path, error=ShardError),
                  record, key, verify=True, advice="")
  except (json.JSONDecodeError, KeyError, TypeError, ShardError) as e:
    reason = e if isinstance(e, ShardError) else f"{path}: unreadable ({e})"
    print(f"warning: {reason}; redoing shard {index} of {split}",
          file=sys.stderr)
    return False
  return True


def _check_file(path: pathlib.Path, record: dict, key: str, verify: bool,
                advice: str) -> None:
  """ShardError naming `path` unless it exists with the recorded size (and,
  with verify, the recorded checksum)."""
  if not path.exists():
    raise ShardError(f"{path} listed in its shard record is missing{advice}")
  size = record.get("bytes", {}).get(key)  # shards before 2026-12 lack it
  if size is not None and path.stat().st_size != size:
    raise ShardError(f"{path}: {path.stat().st_size} bytes, its record says "
                     f"{size} (truncated or overwritten){advice}")
  if verify and file_sha256(path) != record["sha256"][key]:
    raise ShardError(f"{path}: checksum does not match its record{advice}")


def write_shard(root, split: str, index: int, images: np.ndarray,
                poses: np.ndarray, names: Iterable[str],
                extra: dict | None = None) -> dict:
  """Writes one complete shard; returns its record.

  extra: JSON-able per-photo facts the generator knows (synthesis records
  each photo's coverage), kept in the record and so in the manifest.
  """
  images = np.ascontiguousarray(images, dtype=np.uint8)
  poses = np.ascontiguousarray(poses, dtype=np.float32)
  names = np.asarray(list(names), dtype=str)
  n = len(images)
  if images.ndim != 4 or images.shape[-1] != 3:
    raise ShardError(f"images must be [n, H, W, 3] uint8, got {images.shape}")
  if poses.shape != (n, POSE_WIDTH) or names.shape != (n,):
    raise ShardError(f"shard {split}/{index}: {n} images but poses "
                     f"{poses.shape} and names {names.shape}")
  stem = shard_stem(root, split, index)
  stem.parent.mkdir(parents=True, exist_ok=True)
  record = {"index": index, "count": n, "files": {}, "sha256": {},
            **(extra or {})}
  for key, array in zip(_ARRAYS, (images, poses, names)):
    final = stem.parent / f"{stem.name}.{key}.npy"
    with atomic.writing(final) as f:
      np.save(f, array)
    record["files"][key] = final.name
    record["sha256"][key] = file_sha256(final)
    record.setdefault("bytes", {})[key] = final.stat().st_size
  write_json_atomic(stem.with_suffix(".json"), record)
  return record


def write_manifest(root, splits: dict[str, int], meta: dict) -> dict:
  """Collects the shard records of `splits` ({split: num_shards}).

  `meta` carries what the generator knows: image size, intrinsics after
  resize/crop, the generating config and seed. Raises ShardError naming the
  first missing shard.
  """
  root = pathlib.Path(root)
  manifest = {"format": FORMAT, **meta, "splits": {}}
  for split, num_shards in splits.items():
    records = []
    for index in range(num_shards):
      path = shard_stem(root, split, index).with_suffix(".json")
      if not path.exists():
        raise ShardError(f"{path}: shard {index} of split {split!r} is "
                         "missing; rerun the generator to finish it")
      records.append(json.loads(path.read_text()))
    manifest["splits"][split] = {
        "count": sum(r["count"] for r in records), "shards": records}
  write_json_atomic(root / "manifest.json", atomic.with_checksum(manifest))
  return manifest


def read_manifest(root) -> dict:
  path = pathlib.Path(root) / "manifest.json"
  if not path.exists():
    raise ShardError(f"{path} does not exist: not a complete shard directory")
  try:
    manifest = json.loads(path.read_text())
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise ShardError(f"{path} is not valid JSON: {e}") from None
  manifest = atomic.checked(manifest, path, ShardError)
  if not isinstance(manifest, dict):
    raise ShardError(f"{path}: not a manifest (a JSON object)")
  if manifest.get("format") != FORMAT:
    raise ShardError(f"{path}: format {manifest.get('format')!r}, expected "
                     f"{FORMAT!r}")
  return manifest


def redo_advice(manifest: dict, index: int, split: str) -> str:
  """What a user runs to replace a bad shard, by who wrote it."""
  if manifest.get("generator") == "posejax.synthesize":
    return (f"rerun python -m posejax.synthesize with the same arguments; "
            f"it redoes shard {index} of {split}")
  return "rerun python -m posejax.prepare with --overwrite to rewrite the shards"


class ShardedSplit:
  """One split of a shard directory as a random-access sequence.

  Arrays are memory-mapped, so opening 100k photos costs nothing and
  `__getitem__` reads one image from the page cache.
  """

  def __init__(self, root, split: str, verify: bool = False):
    self.root = pathlib.Path(root)
    self.split = split
    self.manifest = read_manifest(self.root)
    if split not in self.manifest["splits"]:
      raise ShardError(f"{self.root}/manifest.json has no split {split!r}; "
                       f"it has {sorted(self.manifest['splits'])}")
    self.images, self.poses, self.names = [], [], []
    for record in self.manifest["splits"][split]["shards"]:
      arrays = []
      advice = "; " + redo_advice(self.manifest, record["index"], split)
      for key in _ARRAYS:
        path = atomic.inside(self.root / split, record["files"][key],
                             self.root / "manifest.json", error=ShardError)
        # Size always (a stat): a truncated file must not reach np.load,
        # whose error names no file. The checksum of the small pose and name
        # arrays always (a flipped byte in a pose is a silently wrong
        # score), of the images on request (verify; evaluate's default).
        _check_file(path, record, key, verify or key != "images", advice)
        try:
          arrays.append(np.load(path, mmap_mode="r"))
        except (ValueError, OSError, EOFError) as e:
          raise ShardError(f"{path}: not a readable .npy ({e}){advice}") \
              from None
      if any(len(a) != record["count"] for a in arrays):
        raise ShardError(f"{self.root / split}: shard {record['index']} "
                         f"has arrays of the wrong length{advice}")
      for store, array in zip((self.images, self.poses, self.names), arrays):
        store.append(array)
    counts = [len(a) for a in self.images]
    self._starts = np.cumsum([0] + counts)
    if not counts or self._starts[-1] == 0:
      raise ShardError(f"{self.root}: split {split!r} is empty")

  def __len__(self) -> int:
    return int(self._starts[-1])

  @property
  def image_shape(self) -> tuple[int, int, int]:
    return tuple(self.images[0].shape[1:])

  def _locate(self, i: int) -> tuple[int, int]:
    if not -len(self) <= i < len(self):
      raise IndexError(f"index {i} out of range for {len(self)} images")
    i %= len(self)
    shard = int(np.searchsorted(self._starts, i, side="right") - 1)
    return shard, i - int(self._starts[shard])

  def __getitem__(self, i: int) -> dict[str, np.ndarray]:
    shard, j = self._locate(int(i))
    return {"image": np.asarray(self.images[shard][j]),
            "pose": np.asarray(self.poses[shard][j]),
            "name": str(self.names[shard][j])}

  def all_poses(self) -> np.ndarray:
    return np.concatenate([np.asarray(p) for p in self.poses])

  def all_names(self) -> list[str]:
    return [str(n) for names in self.names for n in names]


class EveryKth:
  """Every k-th item of a ShardedSplit (0, k, 2k, ...), with its interface.

  Shards keep capture order, so this thins a walk evenly along it: how a
  run sees a sparser capture of the same place without a second
  preparation (config.data.real_every, python -m posejax.evaluate
  --retrieval --every).
  """

  def __init__(self, split: ShardedSplit, k: int):
    if int(k) != k or k < 1:
      raise ShardError(f"{split.root}: keep every k-th {split.split} image "
                       f"needs an integer k >= 1, got {k!r}")
    self.base, self.k = split, int(k)
    self.root, self.split, self.manifest = split.root, split.split, \
        split.manifest
    self.image_shape = split.image_shape

  def __len__(self) -> int:
    return (len(self.base) + self.k - 1) // self.k

  def __getitem__(self, i: int) -> dict[str, np.ndarray]:
    if not -len(self) <= i < len(self):
      raise IndexError(f"index {i} out of range for {len(self)} images")
    return self.base[(int(i) % len(self)) * self.k]

  def all_poses(self) -> np.ndarray:
    return self.base.all_poses()[::self.k]

  def all_names(self) -> list[str]:
    return self.base.all_names()[::self.k]


def every_kth(split: ShardedSplit, k: int):
  """`split` itself for k = 1, else its EveryKth view."""
  return split if k == 1 else EveryKth(split, k)
