"""The scene directory (docs/scenes.md): writing it atomically, and reading it.

prepare builds the whole directory under `<out>.partial-<pid>` and renames
it into place last, so a failed run never leaves a scene.json behind and a
directory with scene.json is complete. Later stages open it with
`SceneDir(path)`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import shutil
import sys
from typing import Callable, Iterable

import numpy as np
from tqdm import tqdm

from posejax import atomic, imaging, ply, shards
from posejax.camera import Pinhole
from posejax.scene import labels

MAX_PER_SHARD = 1000


class SceneError(ValueError):
  """A scene directory that is missing or incomplete."""


@contextlib.contextmanager
def staging(out, overwrite: bool = False):
  """Yields a temporary sibling of `out`; renames it to `out` on success.

  One prepare per `out` at a time: a second gets a SceneError naming the
  first's pid (the lock, `<out>.partial.lock`, goes with its process)."""
  out = pathlib.Path(out)
  with atomic.exclusive(out.with_name(f"{out.name}.partial.lock"),
                        "posejax.prepare", error=SceneError):
    with _staging(out, overwrite) as tmp:
      yield tmp


@contextlib.contextmanager
def _staging(out: pathlib.Path, overwrite: bool):
  if out.exists() and any(out.iterdir()) and not overwrite:
    raise SceneError(f"{out}: exists and is not empty (pass --overwrite to "
                     "replace it)")
  # Folders of earlier runs that were killed (SIGKILL runs no cleanup).
  for stale in out.parent.glob(f"{out.name}.partial-*"):
    pid = stale.name[len(out.name) + len(".partial-"):].split("-")[0]
    if pid.isdigit() and not atomic.pid_alive(int(pid)):
      shutil.rmtree(stale, ignore_errors=True)
  tmp = out.with_name(f"{out.name}.partial-{os.getpid()}")
  if tmp.exists():
    shutil.rmtree(tmp)
  tmp.mkdir(parents=True)
  try:
    yield tmp
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise
  # The old scene stays whole until the new one is in place: moved aside,
  # not deleted, before the rename (only the two renames lie between).
  old = None
  if out.exists():
    old = out.with_name(f"{out.name}.partial-{os.getpid()}-old")
    os.replace(out, old)
  os.replace(tmp, out)
  if old is not None:
    shutil.rmtree(old, ignore_errors=True)


# --- real-frame shards -------------------------------------------------------

def write_frame_shards(root, splits: dict[str, tuple[list[str], np.ndarray]],
                       load: Callable[[str], np.ndarray], size: int,
                       shard_camera: Pinhole, meta: dict) -> dict:
  """Shards of real frames: load(name) -> undistorted frame, then
  imaging.square_image, so they match synthesized photos pixel for pixel."""
  counts = {}
  for split, (names, rows) in splits.items():
    chunks = [slice(i, i + MAX_PER_SHARD)
              for i in range(0, max(len(names), 1), MAX_PER_SHARD)]
    for index, sl in enumerate(chunks):
      batch = names[sl]
      images = np.zeros((len(batch), size, size, 3), np.uint8)
      for k, name in enumerate(tqdm(batch, desc=f"shards: {split}",
                                    unit="frame", leave=False)):
        images[k] = imaging.square_image(load(name), size)
      shards.write_shard(root, split, index, images, rows[sl], batch)
    counts[split] = len(chunks)
  return shards.write_manifest(root, counts, {
      "image_size": size, "camera": shard_camera.to_dict(),
      "source": "real frames (undistorted, imaging.square_image)", **meta})


# --- small writers -----------------------------------------------------------

def write_json(path, data) -> None:
  shards.write_json_atomic(pathlib.Path(path), data)


# SHA-256 of every stored frame, written by prepare: a frame JPEG has no
# checksum of its own, and one flipped byte decodes to a silently wrong
# picture (libjpeg warns about markers, not about entropy-coded data).
FRAME_SUMS = "frames.sha256.json"


def write_frame_sums(scene) -> None:
  frames = pathlib.Path(scene) / "frames"
  sums = {f.name: shards.file_sha256(f) for f in sorted(frames.glob("*.jpg"))}
  write_json(pathlib.Path(scene) / FRAME_SUMS, atomic.with_checksum(sums))


def write_labels(scene, split: str, names: list[str], rows) -> None:
  labels.write(pathlib.Path(scene) / "labels" / f"{split}.csv", names, rows)


# --- the reader other stages use --------------------------------------------

class SceneDir:
  """A complete scene directory, as prepare wrote it: the one reader of its
  scene.json. Every error is a SceneError that names the file."""

  def __init__(self, path):
    self.path = pathlib.Path(path)
    self.meta_path = self.path / "scene.json"
    if not self.meta_path.exists():
      raise SceneError(f"{self.meta_path}: missing (not a prepared scene "
                       "directory; run python -m posejax.prepare)")
    try:
      self.meta = json.loads(self.meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise SceneError(f"{self.meta_path}: not valid JSON ({e}); rerun "
                       "python -m posejax.prepare --overwrite") from None
    if not isinstance(self.meta, dict):
      raise SceneError(f"{self.meta_path}: not a JSON object")
    self.meta = atomic.checked(self.meta, self.meta_path, SceneError)

  def check_file(self, name: str) -> None:
    """SceneError unless scene.json's recorded checksum of `name` (split.json,
    points.ply) holds; scenes prepared before the record: unchecked."""
    want = self.meta.get("files_sha256", {}).get(name)
    path = self.path / name
    if want is not None and path.exists() and shards.file_sha256(path) != want:
      raise SceneError(f"{path}: its checksum differs from the one scene.json "
                       "recorded (edited by hand or corrupt); rerun python -m "
                       "posejax.prepare --overwrite")

  def _camera(self, key: str) -> Pinhole:
    try:
      cam = Pinhole.from_dict(self.meta[key])
    except (KeyError, TypeError, ValueError) as e:
      raise SceneError(f"{self.meta_path}: no usable {key!r} entry "
                       f"({type(e).__name__}: {e})") from None
    values = (cam.fx, cam.fy, cam.cx, cam.cy)
    if (not all(math.isfinite(v) for v in values) or cam.fx <= 0
        or cam.fy <= 0 or cam.width <= 0 or cam.height <= 0):
      raise SceneError(f"{self.meta_path}: {key!r} {cam.to_dict()} is not a "
                       "camera (finite, positive focal lengths and size)")
    return cam

  @property
  def name(self) -> str:
    return self.meta.get("name", self.path.name)

  @property
  def pinhole(self) -> Pinhole:
    """The undistorted frame camera (what SfM poses project through)."""
    return self._camera("pinhole")

  @property
  def shard_camera(self) -> Pinhole:
    """The pinhole of every shard image (after imaging.square_camera),
    checked against the pinhole and shard size it was made from and against
    the shards' own record of it: an edited focal length in one of them is
    named, not rendered with."""
    cam = self._camera("shard_camera")
    want = imaging.square_camera(self.pinhole, self.shard_size)
    records = [("pinhole and shard_size", want.to_dict())]
    manifest = self.path / "shards" / "manifest.json"
    if manifest.exists():
      try:
        records.append((str(manifest), shards.read_manifest(
            self.path / "shards").get("camera")))
      except shards.ShardError as e:
        raise SceneError(str(e)) from None
    for source, other in records:
      if other is None:
        continue
      if any(abs(float(other[k]) - v) > 1e-6 * max(1.0, abs(v))
             for k, v in cam.to_dict().items()):
        raise SceneError(f"{self.meta_path}: shard_camera {cam.to_dict()} "
                         f"disagrees with {source} ({other}); edited by "
                         "hand? rerun python -m posejax.prepare --overwrite")
    return cam

  @property
  def shard_size(self) -> int:
    try:
      size = int(self.meta["shard_size"])
    except (KeyError, TypeError, ValueError, OverflowError) as e:
      raise SceneError(f"{self.meta_path}: no usable 'shard_size' "
                       f"({type(e).__name__}: {e})") from None
    if size <= 0:
      raise SceneError(f"{self.meta_path}: shard_size {size} is not a size")
    return size

  @property
  def frame_camera(self) -> dict | None:
    """The frames' own camera with its distortion, or None if they are
    already pinhole."""
    return self.meta.get("camera") or None

  @property
  def metric(self) -> bool:
    """Whether one unit is a metre (alignment.metric)."""
    return bool(self.meta.get("alignment", {}).get("metric", False))

  @property
  def imported_poses(self) -> bool:
    """Whether the scene was prepared from imported poses (--poses)."""
    return self.meta.get("source", {}).get("poses") is not None

  @property
  def rotation_from_imported(self) -> np.ndarray:
    """R with x_scene = R x_imported: how prepare levelled the imported
    frame (identity when it was already gravity-up)."""
    level = self.meta.get("alignment", {}).get("level", {})
    return np.asarray(level.get("R_scene_from_imported", np.eye(3)), float)

  @property
  def split(self) -> dict[str, list[str]]:
    """split.json: {split: [frame names]}, each name checked to stay inside
    the scene (atomic.safe_name)."""
    path = self.path / "split.json"
    try:
      self.check_file("split.json")
      split = json.loads(path.read_text())
    except FileNotFoundError:
      raise SceneError(f"{path}: missing (an incomplete scene; rerun "
                       "python -m posejax.prepare --overwrite)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise SceneError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(split, dict) or not all(
        isinstance(v, list) for v in split.values()):
      raise SceneError(f"{path}: not a {{split: [names]}} object")
    for names in split.values():
      for n in names:
        atomic.safe_name(n, path, SceneError)
    return split

  def labels(self, split: str) -> tuple[list[str], np.ndarray]:
    """labels/<split>.csv: split is train, testA, or e.g. testA_gt."""
    return labels.read(self.path / "labels" / f"{split}.csv")

  def has_labels(self, split: str) -> bool:
    return (self.path / "labels" / f"{split}.csv").exists()

  def shards(self, split: str, verify: bool = False) -> shards.ShardedSplit:
    """The real-frame shards (train, testA)."""
    return shards.ShardedSplit(self.path / "shards", split, verify=verify)

  def points(self) -> tuple[np.ndarray, np.ndarray]:
    """points.ply in the world frame: (xyz [N, 3], rgb uint8 [N, 3])."""
    self.check_file("points.ply")
    try:
      return ply.read(self.path / "points.ply")
    except ply.PlyError as e:
      raise SceneError(str(e)) from None

  def check_frame(self, path) -> None:
    """SceneError unless the frame file matches the checksum prepare
    recorded for it (frames.sha256.json; scenes without one: unchecked)."""
    if not hasattr(self, "_frame_sums"):
      sums_path = self.path / FRAME_SUMS
      try:
        self._frame_sums = (atomic.checked(json.loads(sums_path.read_text()),
                                           sums_path, SceneError)
                            if sums_path.exists() else {})
      except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{sums_path}: not valid JSON ({e})") from None
    path = pathlib.Path(path)
    want = self._frame_sums.get(path.name)
    if want is not None and shards.file_sha256(path) != want:
      raise SceneError(f"{path}: its checksum differs from the one prepare "
                       f"recorded in {FRAME_SUMS} (corrupt or replaced); "
                       "rerun python -m posejax.prepare --overwrite")

  def frame_path(self, name: str) -> pathlib.Path:
    return atomic.inside(self.path / "frames", name, self.meta_path, ".jpg",
                         SceneError)

  def synth_dir(self, name: str) -> pathlib.Path:
    return self.path / "synth" / name


def synth_name(name: str, preset: str) -> str:
  """The set under synth/ that a run or command naming `name` means: that
  one, or with no name the preset's own (`synthesize --preset P` writes
  synth/P, so a run at preset P reads it). PoseNet*'s config keeps ""
  instead, which the input pipeline reads as "no synthesized photos"."""
  return name or preset


def fail(message: str, code: int = 2) -> None:
  """The CLI's one way out on bad input: `error: <file>: <problem>`."""
  print(f"error: {message}", file=sys.stderr)
  raise SystemExit(code)


def names_rows(poses: dict, names: Iterable[str]):
  """(names, [N, 10]) for the names that have a row in `poses`."""
  names = [n for n in names if n in poses]
  rows = np.array([poses[n] for n in names]).reshape(-1, 10)
  return names, rows
