"""COLMAP models read and written by pycolmap, in a child process.

pycolmap.Reconstruction reads and writes COLMAP's text and binary models
(cameras, images, points3D, and COLMAP 4's rigs and frames), so no COLMAP
byte or line layout is spelled out here. It runs in a child interpreter
(`python -m posejax.scene.colmap_model JOB`): a process that has imported
pycolmap crashed in zlib when Pillow then wrote a PNG (docs/decisions.md,
"Pitfalls"), and prepare and predict write images. A fresh interpreter
rather than multiprocessing's spawn, which re-runs the caller's main
script in the child: a user's script without a __main__ guard would run
again there. What crosses between the processes is numpy arrays and plain
dicts, pickled to a private temporary folder: each image's cam_from_world
comes back as its quaternion and t, and a pose goes in as the (qw, qx, qy,
qz) quaternion posejax.geometry made, so geometry is the one place a
rotation changes form (and normalizes what a file holds), and files keep
qw >= 0 (docs/conventions.md; pycolmap's own conversion from a matrix gave
qw < 0 for 613 of 2,000 random rotations).

posejax.scene.formats turns a `Model` into its Poses (read_colmap,
write_colmap); posejax.poses writes predicted poses as an images.txt.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import pickle
import subprocess
import sys
import tempfile

import numpy as np

from posejax import atomic, geometry

# pycolmap's Rotation3d holds (qx, qy, qz, qw); geometry's are (qw, ...).
_XYZW, _WXYZ = [1, 2, 3, 0], [3, 0, 1, 2]
# The camera predicted poses are written with: an images.txt names a
# CAMERA_ID, and pycolmap needs a camera behind it. Only images.txt is kept.
_NO_CAMERA = {"model": "SIMPLE_PINHOLE", "width": 1, "height": 1,
              "params": [1.0, 0.5, 0.5]}


class ColmapError(ValueError):
  """A COLMAP model pycolmap cannot read or write; names the file or folder."""


@dataclasses.dataclass
class Model:
  """A COLMAP model's posed images, in image id order, and its 3D points."""
  names: list[str]           # image names as the model has them ("a.jpg")
  q_wxyz: np.ndarray         # [N, 4] cam_from_world quaternion, as stored
  r_cw: np.ndarray | None    # [N, 3, 3] its rotation (geometry's, in read)
  t: np.ndarray              # [N, 3] cam_from_world translation
  camera_ids: list[int]      # per image
  cameras: dict[int, dict]   # id -> {"model", "width", "height", "params"}
  points: np.ndarray | None  # [M, 3]; None where the model has no points3D
  colors: np.ndarray | None  # [M, 3] uint8


def is_binary(model_dir) -> bool:
  """Whether a model folder holds the binary form (images.bin), which wins
  over a text one beside it."""
  return (pathlib.Path(model_dir) / "images.bin").exists()


def read(model_dir) -> Model:
  """The model in `model_dir` (images.bin, else images.txt, and the files
  beside it); ColmapError naming the file that is missing or the folder
  pycolmap could not read."""
  d = pathlib.Path(model_dir)
  ext = ".bin" if is_binary(d) else ".txt"
  for name in ("cameras", "images"):
    if not (d / f"{name}{ext}").exists():
      raise ColmapError(f"{d / (name + ext)}: no such file")
  kind = "binary" if ext == ".bin" else "text"
  model = _in_child(_read, str(d), ext,
                    what=f"{d}: corrupt or unsupported COLMAP {kind} model")
  model.r_cw = geometry.matrix_from_quat(model.q_wxyz).reshape(-1, 3, 3)
  return model


def write(model_dir, names, q_wxyz, t, camera: dict, points, colors,
          binary: bool = False) -> None:
  """A model of one camera, images named `names` at cam_from_world
  (q_wxyz [N, 4], t [N, 3]), and points with no tracks; each file is
  written all or nothing."""
  d = pathlib.Path(model_dir)
  _check_names(names, d)
  d.mkdir(parents=True, exist_ok=True)
  _in_child(_write, str(d), None, list(names), np.asarray(q_wxyz, np.float64),
            np.asarray(t, np.float64), camera,
            np.asarray(points, np.float64).reshape(-1, 3),
            np.asarray(colors, np.uint8).reshape(-1, 3), binary,
            what=f"{d}: cannot write this COLMAP model")


def write_images_text(path, names, q_wxyz, t) -> None:
  """COLMAP's images.txt alone, all images on CAMERA_ID 1 and with no 2D
  points (predicted poses: no intrinsics to write)."""
  path = pathlib.Path(path)
  _check_names(names, path)
  _in_child(_write, str(path.parent), path.name, list(names),
            np.asarray(q_wxyz, np.float64), np.asarray(t, np.float64),
            _NO_CAMERA, np.zeros((0, 3)), np.zeros((0, 3), np.uint8), False,
            what=f"{path}: cannot write it as a COLMAP images.txt")


def _check_names(names, where) -> None:
  """COLMAP's text reader ends a name at its first space (pycolmap reads
  "IMG 1.jpg" back as "IMG"), so such a name is refused before writing."""
  spaced = [n for n in names if any(c.isspace() for c in n)]
  if spaced:
    raise ColmapError(f"{where}: COLMAP cannot hold image names with spaces "
                      f"({spaced[0]!r}); rename the images")


def _in_child(fn, *args, what: str):
  """fn(*args, what=what) in a child interpreter (pycolmap never loads in
  this process); its ColmapError or OSError is raised here."""
  root = str(pathlib.Path(__file__).resolve().parents[2])  # posejax's parent
  env = dict(os.environ, PYTHONPATH=os.pathsep.join(
      [root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
  with tempfile.TemporaryDirectory() as tmp:
    job = pathlib.Path(tmp) / "job.pkl"
    job.write_bytes(pickle.dumps((fn.__name__, args, what)))
    r = subprocess.run([sys.executable, "-m", __name__, str(job)], env=env,
                       stdin=subprocess.DEVNULL, capture_output=True,
                       text=True, check=False)
    result = job.with_suffix(".out")
    if not result.exists():
      tail = r.stderr.strip().splitlines()[-1:] or ["no message"]
      raise ColmapError(f"{what} (pycolmap's process died, exit {r.returncode}:"
                        f" {tail[0][:300]})")
    ok, value = pickle.loads(result.read_bytes())
  if not ok:
    raise value
  return value


def _child(job: str) -> None:
  """The child's side of _in_child: runs the job, pickles its answer."""
  name, args, what = pickle.loads(pathlib.Path(job).read_bytes())
  try:
    answer = (True, {"_read": _read, "_write": _write}[name](*args, what=what))
  except (ColmapError, OSError) as e:
    answer = (False, e)
  pathlib.Path(job).with_suffix(".out").write_bytes(pickle.dumps(answer))


def _pycolmap():
  import pycolmap  # pylint: disable=g-import-not-at-top
  pycolmap.logging.minloglevel = 3  # its errors come back as ColmapError
  return pycolmap


def _read(d: str, ext: str, *, what: str) -> Model:
  pycolmap = _pycolmap()
  rec = pycolmap.Reconstruction()
  try:
    with tempfile.TemporaryDirectory() as tmp:
      # pycolmap needs a points3D file, which a model of poses alone may
      # lack: it reads a copy with an empty one written by pycolmap.
      src = _with_points(pycolmap, pathlib.Path(d), ext, pathlib.Path(tmp))
      (rec.read_binary if ext == ".bin" else rec.read_text)(str(src))
  except (ValueError, IndexError, RuntimeError) as e:
    raise ColmapError(f"{what} ({type(e).__name__}: {e})") from None
  images = [rec.images[i] for i in sorted(rec.images)]
  images = [im for im in images if im.has_pose]  # unregistered: no pose
  poses = [im.cam_from_world() for im in images]
  q_xyzw = np.array([np.asarray(c.rotation.quat) for c in poses],
                    np.float64).reshape(-1, 4)
  cameras = {int(i): {"model": c.model.name, "width": int(c.width),
                      "height": int(c.height),
                      "params": [float(v) for v in c.params]}
             for i, c in rec.cameras.items()}
  points = colors = None
  if (pathlib.Path(d) / f"points3D{ext}").exists():
    ids = sorted(rec.points3D)
    points = np.array([rec.points3D[i].xyz for i in ids],
                      np.float64).reshape(-1, 3)
    colors = np.array([rec.points3D[i].color for i in ids],
                      np.uint8).reshape(-1, 3)
  return Model([im.name for im in images], q_xyzw[:, _WXYZ], None,
               np.array([np.asarray(c.translation) for c in poses],
                        np.float64).reshape(-1, 3),
               [int(im.camera_id) for im in images], cameras, points, colors)


def _with_points(pycolmap, d: pathlib.Path, ext: str,
                 tmp: pathlib.Path) -> pathlib.Path:
  """d itself when it has a points3D file, else a copy of its files in tmp
  beside an empty points3D of pycolmap's."""
  if (d / f"points3D{ext}").exists():
    return d
  empty = tmp / "empty"
  empty.mkdir()
  (pycolmap.Reconstruction().write_binary if ext == ".bin" else
   pycolmap.Reconstruction().write_text)(str(empty))
  copy = tmp / "model"
  copy.mkdir()
  (empty / f"points3D{ext}").rename(copy / f"points3D{ext}")
  for f in d.iterdir():
    if f.suffix == ext and f.is_file():
      (copy / f.name).write_bytes(f.read_bytes())
  return copy


def _write(d: str, images_as: str | None, names, q_wxyz, t, camera, points,
           colors, binary: bool, *, what: str) -> None:
  """The model's files into folder d, or with images_as its images.txt
  alone, under that name."""
  pycolmap = _pycolmap()
  rec = pycolmap.Reconstruction()
  try:
    if camera["model"] not in pycolmap.CameraModelId.__members__:
      raise ValueError(f"camera model {camera['model']!r} is not COLMAP's")
    cam = pycolmap.Camera(model=camera["model"], width=int(camera["width"]),
                          height=int(camera["height"]),
                          params=[float(v) for v in camera["params"]],
                          camera_id=1)
    if not cam.verify_params():
      raise ValueError(f"{camera['model']} takes other than "
                       f"{len(camera['params'])} params")
    rec.add_camera_with_trivial_rig(cam)
    for k, (name, q, tk) in enumerate(zip(names, q_wxyz, t)):
      rec.add_image_with_trivial_frame(
          pycolmap.Image(name=name, camera_id=1, image_id=k + 1),
          pycolmap.Rigid3d(pycolmap.Rotation3d(q[_XYZW]), tk))
    for xyz, rgb in zip(points, colors):
      # Error 0 as posejax has always written it (pycolmap's default is
      # -1): points without tracks have no reprojection error either way.
      rec.points3D[rec.add_point3D(xyz, pycolmap.Track(), rgb)].error = 0.0
  except (ValueError, IndexError, RuntimeError) as e:
    raise ColmapError(f"{what} ({type(e).__name__}: {e})") from None
  with tempfile.TemporaryDirectory() as tmp:
    (rec.write_binary if binary else rec.write_text)(tmp)
    files = sorted(pathlib.Path(tmp).iterdir())
    if images_as is not None:
      files = [f for f in files if f.name == "images.txt"]
    for f in files:
      atomic.write_bytes(pathlib.Path(d) / (images_as or f.name),
                         f.read_bytes())


if __name__ == "__main__":
  # By its package name, so what the child pickles (Model, ColmapError)
  # unpickles in the parent as the same classes.
  from posejax.scene import colmap_model  # pylint: disable=g-import-not-at-top,import-self
  colmap_model._child(sys.argv[1])  # pylint: disable=protected-access
