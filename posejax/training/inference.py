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

from posejax import atomic, camera, configlib, geometry, models, shards
from posejax.models import backends
from posejax.scene import scene_dir as sd
from posejax.training import anchors as anchors_lib
from posejax.training import losses, preprocessing
from posejax.training import checkpointing
from posejax.training.checkpointing import Checkpointer


def rows_from_prediction(pred: np.ndarray, kind: str) -> np.ndarray:
  """[N, TARGET_WIDTH[kind]] head outputs -> [N, 10] label rows."""
  r_wc, p = geometry.matrix_from_target(np.asarray(pred, np.float64), kind)
  return geometry.label_from_pose(r_wc, p)


class Predictor:
  """Callable: uint8 images [N, S, S, 3] -> float64 label rows [N, 10]."""

  def __init__(self, config, variables, stats: dict, step: int | None = None,
               ops=None):
    """stats: the workdir's mean.json ({"mean", "target_mean", "target_std"},
    and the anchors config.model asks for). ops: the model's layer forms
    (backends.for_platform()'s by default)."""
    self.config = config
    self.step = step
    self.kind = losses.target_kind(config.loss)
    ops = backends.for_platform().ops if ops is None else ops
    self.model = models.build(config.model, self.kind, ops)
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
    self.decode_args = (shift, scale,
                        anchors_lib.from_stats(config.model, stats, self.kind))
    self._apply = jax.jit(self.forward)

  def forward(self, variables, x, model=None):
    """The main-head target of `model` (this predictor's by default) for
    normalized crops x (traceable; the ONNX export traces this with the
    plain model, not the jitted form, whose cache it would share)."""
    model = self.model if model is None else model
    return models.decode_outputs(*model.apply(variables, x, train=False),
                                 *self.decode_args)[0]

  def predict_raw(self, images) -> np.ndarray:
    """The model's own output ([N, 6] or [N, 7]) for uint8 images."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
      raise ValueError(f"images must be uint8 [N, S, S, 3], got "
                       f"{images.dtype} {images.shape}")
    crop = self.config.data.crop
    side = preprocessing.net_side(self.config)
    out = []
    for start in range(0, len(images), self.batch_size):
      chunk = images[start:start + self.batch_size]
      n = len(chunk)
      x = preprocessing.center_crop(chunk, crop)
      if side != crop:
        x = preprocessing.resize_square(x, side)
      x = preprocessing.normalize(x, self.mean, self.std)
      # Padded to a power of two: a few compiled shapes serve every call,
      # and one photo costs a batch of one, not of eval.batch_size.
      pad = min(self.batch_size, 1 << (n - 1).bit_length()) - n
      if pad > 0:
        x = np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)])
      out.append(np.asarray(self._apply(self.variables, x))[:n])
    if not out:
      return np.zeros((0, models.TARGET_WIDTH[self.kind]), np.float32)
    return np.concatenate(out)

  def __call__(self, images) -> np.ndarray:
    return rows_from_prediction(self.predict_raw(images), self.kind)


class WorkdirError(ValueError):
  """A workdir the CLIs cannot predict from; the message names it."""


# Written into a training workdir at its start (posejax.train): what a
# query needs from the scene, so a workdir predicts and exports without its
# scene directory (posejax.localizer).
FACTS_FILE = "localizer.json"


def scene_facts(scene_dir) -> dict:
  """What a query needs from a scene directory (JSON-able): the shard size
  every photo is squared to, the capture camera with its distortion and the
  pinhole it is undistorted onto, the units, the imported frame's rotation.

  From scene.json where prepare wrote one; a directory holding only shards
  (tests, hand-made scenes) gives the shard manifest's size and camera.
  """
  path = pathlib.Path(scene_dir)
  if (path / "scene.json").exists():
    try:
      scene = sd.SceneDir(path)
      return {
          "scene": scene.name, "image_size": scene.shard_size,
          "shard_camera": scene.shard_camera.to_dict(),
          "camera": scene.frame_camera, "pinhole": scene.pinhole.to_dict(),
          "units": "m" if scene.metric else "sfm units (scale unknown)",
          "rotation_scene_from_imported":
              (scene.rotation_from_imported.tolist()
               if scene.imported_poses else None),
          "bounds": scene.meta.get("bounds")}
    except sd.SceneError as e:
      raise WorkdirError(str(e)) from None
  try:
    manifest = shards.read_manifest(path / "shards")
  except (shards.ShardError, OSError) as e:
    raise WorkdirError(f"{path}: neither scene.json nor readable shards "
                       f"({e})") from None
  return {"scene": path.name, "image_size": int(manifest["image_size"]),
          "shard_camera": manifest.get("camera"), "camera": None,
          "pinhole": None, "units": "scene units",
          "rotation_scene_from_imported": None, "bounds": None}


def write_facts(workdir, scene_dir) -> None:
  """W/localizer.json, once (a resumed run keeps the facts it started with)."""
  path = pathlib.Path(workdir) / FACTS_FILE
  if not path.exists():
    atomic.write_text(path, json.dumps(
        atomic.with_checksum(scene_facts(scene_dir)), indent=2))


def check_facts(facts, source) -> dict:
  """Scene facts as a query uses them, or WorkdirError naming `source`."""
  try:
    facts = atomic.checked(facts, source, WorkdirError)
    if not isinstance(facts, dict):
      raise TypeError("not a JSON object")
    size = facts["image_size"]
    if not isinstance(size, int) or size <= 0:
      raise ValueError(f"image_size {size!r}")
    for key in ("camera", "pinhole"):
      if facts.get(key) is not None and not isinstance(facts[key], dict):
        raise TypeError(f"{key} is not an object")
    if facts.get("camera"):
      c = facts["camera"]
      [float(v) for v in c["params"]]  # pylint: disable=expression-not-assigned
      int(c["width"]), int(c["height"])  # pylint: disable=expression-not-assigned
      camera.Pinhole.from_dict(facts["pinhole"])
  except (KeyError, TypeError, ValueError) as e:
    if isinstance(e, WorkdirError):
      raise
    raise WorkdirError(f"{source}: not usable scene facts "
                       f"({type(e).__name__}: {e})") from None
  return facts


def read_workdir(workdir, step: int | None = None):
  """(config, stats, variables, step) of a training workdir at `step`
  (default: its latest checkpoint); every failure a WorkdirError naming it."""
  workdir = pathlib.Path(workdir)
  for name in ("config.json", "mean.json"):
    if not (workdir / name).exists():
      raise WorkdirError(f"{workdir / name} does not exist: not a "
                         "posejax.train workdir")
  try:
    config = configlib.from_json_file(workdir / "config.json")
  except configlib.ConfigError as e:
    raise WorkdirError(str(e)) from None
  try:
    stats = atomic.checked(json.loads((workdir / "mean.json").read_text()),
                           workdir / "mean.json")
  except (OSError, ValueError) as e:
    raise WorkdirError(f"{workdir / 'mean.json'}: cannot read ({e})") from None
  try:
    ckpt = Checkpointer(workdir / "checkpoints", read_only=True)
    try:
      variables, step = ckpt.restore_variables(step)
    except checkpointing.CorruptCheckpoint as e:
      intact = []
      for s in sorted(ckpt.all_steps(), reverse=True):
        try:
          ckpt.verify(s)
          intact.append(s)
        except checkpointing.CorruptCheckpoint:
          pass
      raise WorkdirError(f"{e}; " + (f"intact steps: {intact}, pick one with "
                                     "--step" if intact else
                                     "no intact checkpoint")) from None
    finally:
      ckpt.close()
  except WorkdirError:
    raise
  except Exception as e:  # pylint: disable=broad-except
    # orbax and TensorStore raise many types; the first line names the file.
    raise WorkdirError(f"{workdir}/checkpoints: cannot restore "
                       f"({type(e).__name__}: {str(e).splitlines()[0][:300]})"
                       ) from None
  return config, stats, variables, step


def load(workdir, step: int | None = None) -> Predictor:
  """The run in `workdir` at `step` (default: its latest checkpoint)."""
  config, stats, variables, step = read_workdir(workdir, step)
  return Predictor(config, variables, stats, step)


def load_workdir(workdir, step: int | None = None) -> Predictor:
  """load() for the CLIs: every failure is a WorkdirError naming the workdir."""
  workdir = pathlib.Path(workdir)
  if not (workdir / "config.json").exists():
    raise WorkdirError(f"{workdir}: no config.json; not a training workdir")
  try:
    return load(workdir, step=step)
  except WorkdirError:
    raise
  except Exception as e:  # pylint: disable=broad-except
    raise WorkdirError(f"{workdir}: cannot load a trained model: {e}") from e
