"""A localizer as an ONNX model, for runtimes without JAX (onnxruntime).

    python -m posejax.export --workdir W --format onnx --out stadium.onnx
    session = onnx_export.OnnxLocalizer("stadium.onnx")
    rows = session(pixels)      # uint8 [B, S, S, 3] -> float32 [B, 10]

OnnxLocalizer runs any number of photos through the model's fixed batch.

The graph is the whole query after the square resize: centre crop, the
optional resize to the net's side, the train mean and std, the network,
the target normalization and anchors, and the conversion of its output to
the 10 label columns (geometry.LABEL_COLUMNS: x y z qw qx qy qz pitch yaw
roll), so its input is the photo at the shard size S (imaging.square_image,
or posejax.localizer.Localizer.prepare, which also undistorts) and the
batch size is fixed at export (1 by default). Its metadata "posejax.localizer" is the localizer
file's meta (camera, units, frame) as JSON.

Converted with jax2onnx from the plain forms of every layer (layers.PLAIN):
the XLA:CPU forms (posejax.models.backends) are JAX-side speed only.
jax2onnx is installed without its declared dependencies (scripts/
bootstrap.sh): they pin orbax-checkpoint below the version posejax uses
and pull equinox, dm-pix, netron and huggingface-hub, none of which the
conversion of these models imports.
"""

from __future__ import annotations

import contextlib
import json
import logging
import types

import numpy as np

from posejax import atomic, geometry, models
from posejax.models import layers
from posejax.training import preprocessing

INPUT_NAME, OUTPUT_NAME = "pixels", "pose"


class OnnxError(RuntimeError):
  """ONNX export or run that failed; names the file."""


@contextlib.contextmanager
def _quiet():
  # jax2onnx imports every plugin it ships and logs a traceback for each
  # one whose library (equinox, dm-pix) is absent; none is needed here.
  # onnx_ir notes every shape-only constant it leaves untyped.
  logs = [logging.getLogger(n) for n in ("jax2onnx", "onnx_ir")]
  levels = [log.level for log in logs]
  for log in logs:
    log.setLevel(logging.ERROR)
  try:
    yield
  finally:
    for log, level in zip(logs, levels):
      log.setLevel(level)


def graph_function(loc):
  """uint8 [B, S, S, 3] -> float32 [B, 10] label rows, traceable by JAX."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  pred = loc.predictor
  crop = int(pred.config.data.crop)
  side = preprocessing.net_side(pred.config)
  variables = loc.variables
  mean, std = np.asarray(pred.mean), np.asarray(pred.std)
  plain = models.build(pred.config.model, pred.kind, layers.PLAIN)

  def query(pixels):
    x = preprocessing.center_crop(pixels, crop).astype(jnp.float32)
    if side != crop:
      x = preprocessing.resize_square(x, side, xp=jnp)
    x = (x - mean) / std
    r_wc, p = geometry.matrix_from_target(
        pred.forward(variables, x, model=plain), pred.kind)
    return geometry.label_from_pose(r_wc, p)

  return query


def export(loc, path, batch: int = 1) -> int:
  """Writes `loc` as an ONNX model taking `batch` photos a call (temporary
  name, then rename); returns its size in bytes."""
  try:
    import onnx  # pylint: disable=g-import-not-at-top
    with _quiet():
      import jax2onnx  # pylint: disable=g-import-not-at-top
  except ImportError as e:
    raise OnnxError(f"ONNX export needs jax2onnx and onnx ({e}); install "
                    "them with scripts/bootstrap.sh test,onnx") from None
  s = loc.image_size
  # A fixed batch: jax2onnx 0.17's lowering of lax.rem (geometry.wrap_deg)
  # fails on a symbolic one.
  spec = types.SimpleNamespace(shape=(int(batch), s, s, 3),
                               dtype=np.dtype(np.uint8))
  with _quiet():
    model = jax2onnx.to_onnx(graph_function(loc), [spec],
                             model_name="posejax_localizer",
                             input_names=[INPUT_NAME],
                             output_names=[OUTPUT_NAME], return_mode="proto")
  meta = loc.meta()
  meta.pop("stats", None)  # inside the graph; the anchors list is long
  onnx.helper.set_model_props(model, {"posejax.localizer": json.dumps(meta)})
  data = model.SerializeToString()
  atomic.write_bytes(path, data)
  return len(data)


class OnnxLocalizer:
  """An exported ONNX localizer run by onnxruntime: pixels -> label rows."""

  def __init__(self, path, threads: int = 0):
    import onnxruntime as ort  # pylint: disable=g-import-not-at-top
    opts = ort.SessionOptions()
    opts.log_severity_level = 3  # no constant-folding notes on every load
    if threads:
      opts.intra_op_num_threads = threads
    try:
      self.session = ort.InferenceSession(str(path), opts,
                                          providers=["CPUExecutionProvider"])
    except Exception as e:  # pylint: disable=broad-except
      raise OnnxError(f"{path}: not a loadable ONNX model ({e})") from None
    props = self.session.get_modelmeta().custom_metadata_map
    self.meta = json.loads(props.get("posejax.localizer", "{}"))
    shape = self.session.get_inputs()[0].shape
    self.batch, self.image_size = int(shape[0]), int(shape[1])

  def __call__(self, pixels: np.ndarray) -> np.ndarray:
    pixels = np.asarray(pixels)
    if pixels.dtype != np.uint8 or pixels.ndim != 4 or pixels.shape[1:] != (
        self.image_size, self.image_size, 3):
      raise ValueError(f"pixels must be uint8 [N, {self.image_size}, "
                       f"{self.image_size}, 3], got {pixels.dtype} "
                       f"{pixels.shape}")
    n, b = len(pixels), self.batch
    if n % b:  # pad the last call to the graph's batch
      pixels = np.concatenate([pixels, np.zeros((b - n % b,) +
                                                pixels.shape[1:], np.uint8)])
    out = [self.session.run([OUTPUT_NAME], {INPUT_NAME: pixels[i:i + b]})[0]
           for i in range(0, len(pixels), b)]
    return np.concatenate(out)[:n]
