"""A trained localizer as one file, and the object that answers with poses.

    loc = posejax.load("stadium.posejax")       # or Localizer.from_workdir(W)
    poses = loc.predict(["a.jpg", "b.png"])      # posejax.poses.Poses
    loc.save("stadium.posejax")

The file holds everything a query needs, so neither the workdir nor the
scene directory has to travel with it: the parameters at one step, the
model and loss config, the train mean and target normalization (mean.json),
and the scene facts (training.inference.scene_facts): the shard size every photo is squared
to, the capture camera with its distortion and the pinhole it is
undistorted onto, the units and the imported frame's rotation.

Layout (little-endian): MAGIC, then uint32 format version, uint64 payload
length, 32-byte SHA-256 of the payload, then the payload: flax msgpack of
{"meta": JSON text, "variables": the parameter tree}. No pickle: loading
runs no code from the file. Loading refuses another format version, a
short file, extra bytes and a checksum mismatch, each naming the file.

Queries go through the training's own preparation: any mode to 8-bit RGB
(imaging.to_rgb8), undistortion onto the scene's pinhole when the photo has
the capture camera's aspect (a photo of another shape is another camera:
it is only squared), then imaging.square_image at the shard size; the
predictor applies the crop and mean itself.
"""

from __future__ import annotations

import datetime
import hashlib
import importlib.metadata
import json
import os
import pathlib
import struct
import warnings

import numpy as np

from posejax import atomic, imaging
from posejax import poses as poses_lib
from posejax.camera import Pinhole

MAGIC = b"\x89POSEJAX-LOCALIZER\r\n\x1a\n"
FORMAT_VERSION = 1
_HEAD = struct.Struct("<IQ32s")  # format version, payload bytes, sha256


class LocalizerError(ValueError):
  """A localizer file, workdir or query that cannot be used; names it."""


def posejax_version() -> str:
  try:
    return importlib.metadata.version("posejax")
  except importlib.metadata.PackageNotFoundError:
    return "unknown"


# ------------------------------------------------------------ scene facts --


def _workdir_facts(workdir, config) -> dict:
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  path = pathlib.Path(workdir) / inference.FACTS_FILE
  if path.exists():
    try:
      return inference.check_facts(json.loads(path.read_text()), path)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise LocalizerError(f"{path}: not valid JSON ({e})") from None
    except inference.WorkdirError as e:
      raise LocalizerError(str(e)) from None
  # Workdirs trained before the file existed: ask their scene directory.
  try:
    return inference.scene_facts(str(config.scene_dir))
  except inference.WorkdirError as e:
    raise LocalizerError(f"{path}: missing, and the run's scene cannot "
                         f"stand in for it: {e}") from None


# ------------------------------------------------------------- file format --


def write_file(path, meta: dict, variables) -> int:
  """Writes a localizer file (temporary name, then rename); returns bytes."""
  from flax import serialization  # pylint: disable=g-import-not-at-top
  payload = serialization.msgpack_serialize(
      {"meta": json.dumps(meta, sort_keys=True),
       "variables": serialization.to_state_dict(variables)})
  data = (MAGIC + _HEAD.pack(FORMAT_VERSION, len(payload),
                             hashlib.sha256(payload).digest()) + payload)
  atomic.write_bytes(path, data)
  return len(data)


def read_file(path) -> tuple[dict, dict]:
  """(meta, variables) of a localizer file; LocalizerError names the file."""
  from flax import serialization  # pylint: disable=g-import-not-at-top
  path = pathlib.Path(path)
  try:
    data = path.read_bytes()
  except FileNotFoundError:
    raise LocalizerError(f"{path}: no such file") from None
  except OSError as e:
    raise LocalizerError(f"{path}: cannot read ({e.strerror})") from None
  if not data.startswith(MAGIC):
    raise LocalizerError(f"{path}: not a posejax localizer (no posejax "
                         "header); make one with python -m posejax.export")
  head = data[len(MAGIC):len(MAGIC) + _HEAD.size]
  if len(head) < _HEAD.size:
    raise LocalizerError(f"{path}: truncated ({len(data)} bytes, the header "
                         "alone needs more)")
  version, length, digest = _HEAD.unpack(head)
  if version != FORMAT_VERSION:
    raise LocalizerError(
        f"{path}: format version {version}; posejax {posejax_version()} "
        f"reads version {FORMAT_VERSION}: export the run again")
  payload = data[len(MAGIC) + _HEAD.size:]
  if len(payload) < length:
    raise LocalizerError(f"{path}: truncated ({len(payload)} of {length} "
                         "payload bytes)")
  if len(payload) > length:
    raise LocalizerError(f"{path}: {len(payload) - length} bytes past the "
                         "end of the localizer (corrupt, or files joined)")
  if hashlib.sha256(payload).digest() != digest:
    raise LocalizerError(f"{path}: checksum mismatch: the file changed after "
                         "it was exported (corrupt); export it again")
  try:
    obj = serialization.msgpack_restore(payload)
    meta = json.loads(obj["meta"])
    variables = obj["variables"]
  except Exception as e:  # pylint: disable=broad-except
    raise LocalizerError(f"{path}: payload cannot be decoded "
                         f"({type(e).__name__}: {e})") from None
  return meta, variables


def _check_finite(variables, where: str) -> None:
  import jax  # pylint: disable=g-import-not-at-top
  bad = [jax.tree_util.keystr(k) for k, v in
         jax.tree_util.tree_leaves_with_path(variables)
         if not np.all(np.isfinite(np.asarray(v)))]
  if bad:
    raise LocalizerError(f"{where}: {len(bad)} parameter arrays hold NaN or "
                         f"inf (first {bad[0]}): not a usable model")


# --------------------------------------------------------------- localizer --


class Localizer:
  """A trained model with its scene facts: images -> poses.Poses."""

  def __init__(self, config, variables, stats: dict, facts: dict,
               step: int | None = None, source: str = ""):
    from posejax.training import inference  # pylint: disable=g-import-not-at-top
    self.config, self.stats, self.facts = config, stats, facts
    self.step, self.source = step, source
    self.variables = variables
    self.image_size = int(facts["image_size"])
    self.predictor = inference.Predictor(config, variables, stats, step)
    self.predictor.image_size = self.image_size
    self._maps = {}  # (width, height) -> undistortion map (None: none)

  @property
  def units(self) -> str:
    return str(self.facts.get("units", "m"))

  @property
  def scene(self) -> str:
    return str(self.facts.get("scene", ""))

  @property
  def num_params(self) -> int:
    return self.predictor.num_params

  # -- loading and saving

  @classmethod
  def from_workdir(cls, workdir, step: int | None = None) -> "Localizer":
    from posejax.training import inference  # pylint: disable=g-import-not-at-top
    workdir = pathlib.Path(workdir)
    try:
      config, stats, variables, step = inference.read_workdir(workdir, step)
    except inference.WorkdirError as e:
      raise LocalizerError(str(e)) from None
    _check_finite(variables, f"{workdir}/checkpoints/{step}")
    return cls(config, variables, stats, _workdir_facts(workdir, config), step,
               str(workdir))

  @classmethod
  def from_file(cls, path) -> "Localizer":
    from posejax import configlib  # pylint: disable=g-import-not-at-top
    meta, variables = read_file(path)
    try:
      config = configlib.from_json_text(meta["config"])
      loc = cls(config, variables, meta["stats"], meta["scene"],
                meta.get("step"), str(path))
    except (KeyError, TypeError, ValueError) as e:
      raise LocalizerError(f"{path}: not a complete localizer "
                           f"({type(e).__name__}: {e})") from None
    _check_finite(variables, str(path))
    return loc

  def meta(self) -> dict:
    from posejax import configlib  # pylint: disable=g-import-not-at-top
    return {"format": "posejax.localizer", "format_version": FORMAT_VERSION,
            "posejax_version": posejax_version(),
            "created": datetime.datetime.now(datetime.timezone.utc)
                       .isoformat(timespec="seconds"),
            "source": self.source, "step": self.step,
            "model": str(self.config.model.name),
            "num_params": self.num_params,
            "config": configlib.to_json(self.config),
            "stats": _jsonable(self.stats), "scene": self.facts}

  def save(self, path) -> int:
    """Writes the one-file localizer; returns its size in bytes."""
    import jax  # pylint: disable=g-import-not-at-top
    return write_file(path, self.meta(), jax.device_get(self.variables))

  def refine_with(self, scene_dir=None) -> None:
    """Renders the scene's dense model at every answer from now on and
    corrects it from the two images (posejax.eval.refine); needs the scene
    directory: `scene_dir`, else the one the run was trained on."""
    from posejax.eval import refine  # pylint: disable=g-import-not-at-top
    scene_dir = scene_dir or str(self.config.get("scene_dir", ""))
    try:
      self.predictor = refine.Refiner(self.predictor, scene_dir=scene_dir)
    except Exception as e:  # pylint: disable=broad-except
      raise LocalizerError(f"{scene_dir or '(no scene_dir)'}: cannot render "
                           f"and refine against it ({type(e).__name__}: {e})"
                           ) from None

  # -- queries

  def prepare(self, image, where: str = "image") -> np.ndarray:
    """A photo (path, PIL image or array) -> uint8 [S, S, 3] as the shards
    store it."""
    if isinstance(image, (str, os.PathLike)):
      rgb = imaging.read_rgb(image)
      where = str(image)
    else:
      rgb = imaging.to_rgb8(image, where)
    return imaging.square_image(self._undistort(rgb, where), self.image_size)

  def _undistort(self, rgb: np.ndarray, where: str) -> np.ndarray:
    camera, pinhole = self.facts.get("camera"), self.facts.get("pinhole")
    if not camera or not pinhole:
      return rgb
    h, w = rgb.shape[:2]
    if (w, h) not in self._maps:
      cw, ch = int(camera["width"]), int(camera["height"])
      if abs(w / h - cw / ch) > 0.01 * cw / ch:
        warnings.warn(f"{where}: {w}x{h} is not the {cw}x{ch} capture "
                      "camera's shape; it is squared without undistortion")
        self._maps[(w, h)] = None
      else:
        pin = Pinhole.from_dict(pinhole)
        if (w, h) != (cw, ch):
          pin = pin.scaled(w / cw)
        self._maps[(w, h)] = imaging.undistort_map(
            imaging.scaled_camera(camera, w, h), pin)
    return imaging.undistort(rgb, self._maps[(w, h)])

  def predict(self, images, frame: str = "scene", batch_size: int = 16,
              progress: bool = False) -> poses_lib.Poses:
    """Poses for images (paths, PIL images or arrays of any size and mode).

    frame: "scene" (prepare's gravity-up frame) or "imported" (the frame of
    the poses the scene was prepared from, `prepare --poses`).
    """
    import tqdm  # pylint: disable=g-import-not-at-top
    if isinstance(images, (str, os.PathLike, np.ndarray)) or hasattr(
        images, "mode"):
      images = [images]
    images = list(images)
    names = [pathlib.Path(x).name if isinstance(x, (str, os.PathLike))
             else f"image_{i:06d}" for i, x in enumerate(images)]
    if len(set(names)) < len(names):  # the same file name in two folders
      names = [str(x) if isinstance(x, (str, os.PathLike)) else n
               for x, n in zip(images, names)]
    rows = []
    for start in tqdm.tqdm(range(0, len(images), batch_size), unit="batch",
                           desc="predict", disable=not progress):
      chunk = images[start:start + batch_size]
      batch = np.stack([self.prepare(x, names[start + i])
                        for i, x in enumerate(chunk)])
      rows.append(np.asarray(self.predictor(batch), np.float64))
    rows = (np.concatenate(rows) if rows
            else np.zeros((0, 10), np.float64))
    bad = ~np.all(np.isfinite(rows), axis=1)
    if bad.any():
      raise LocalizerError(
          f"{self.source}: non-finite poses for {int(bad.sum())} of "
          f"{len(rows)} images (first {names[int(np.argmax(bad))]}): the "
          "model is damaged")
    return self.in_frame(poses_lib.Poses(names, rows, self.units), frame)

  def in_frame(self, p: poses_lib.Poses, frame: str) -> poses_lib.Poses:
    if frame == p.frame:
      return p
    if frame != "imported" or p.frame != "scene":
      raise LocalizerError(f"frame {frame!r}: use 'scene' or 'imported'")
    rot = self.facts.get("rotation_scene_from_imported")
    if rot is None:
      raise LocalizerError(f"{self.source}: the scene was not prepared with "
                           "--poses, so it has no imported frame; use "
                           "frame='scene'")
    return poses_lib.Poses(p.names, poses_lib.to_imported_frame(p.rows, rot),
                           p.units, "imported")


def _jsonable(x):
  if isinstance(x, dict):
    return {str(k): _jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_jsonable(v) for v in x]
  if isinstance(x, np.ndarray):
    return x.tolist()
  if isinstance(x, np.generic):
    return x.item()
  return x


def load(path) -> Localizer:
  """A localizer file (python -m posejax.export) or a training workdir."""
  path = pathlib.Path(path)
  if path.is_dir():
    return Localizer.from_workdir(path)
  return Localizer.from_file(path)
