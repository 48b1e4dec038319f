"""Pose files users already have, read and written.

- instant-ngp / nerfstudio `transforms.json`: camera-to-world 4x4 in OpenGL
  camera axes, shared (or per-frame) intrinsics.
- COLMAP models (text and binary): R_CW quaternion (wxyz) and t per image,
  read and written by pycolmap (posejax.scene.colmap_model).
- Cambridge Landmarks `dataset_*.txt`: image, camera centre, R_CW wxyz.
- 7-Scenes `frame-XXXXXX.pose.txt`: camera-to-world 4x4, OpenCV axes.

Every reader returns `Poses` in the conventions of docs/conventions.md
(R_WC, camera centre); names are file paths without their suffix, relative to the images
root, so they match frame names. Rotations are converted only through
posejax.geometry.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import numpy as np

from posejax import atomic, geometry
from posejax.scene import colmap_model, labels


class FormatError(ValueError):
  """A pose file that is missing or malformed; names the file (and the line,
  in the files posejax parses itself; a COLMAP model pycolmap cannot read
  is named by its folder)."""


@dataclasses.dataclass
class Poses:
  names: list[str]
  r_wc: np.ndarray   # [N, 3, 3]
  p: np.ndarray      # [N, 3]
  camera: dict | None = None  # {"model", "params", "width", "height"}
  points: np.ndarray | None = None  # [M, 3] (COLMAP models)
  colors: np.ndarray | None = None  # [M, 3] uint8

  def as_dict(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {n: (r, p) for n, r, p in zip(self.names, self.r_wc, self.p)}

  def subset(self, names) -> "Poses":
    idx = {n: i for i, n in enumerate(self.names)}
    keep = [idx[n] for n in names]
    return Poses([self.names[i] for i in keep], self.r_wc[keep], self.p[keep],
                 self.camera, self.points, self.colors)


def _stem(path: str) -> str:
  return os.path.splitext(path.replace("\\", "/"))[0]


def _atomic_text(path: pathlib.Path, text: str) -> None:
  atomic.write_text(path, text)


def _check_rotations(path, r, names):
  _check_finite(path, names, r, "rotation")
  err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-1, -2))
  bad = np.flatnonzero(err > 1e-3)
  if len(bad):
    raise FormatError(f"{path}: pose of {names[bad[0]]!r} is not a rotation "
                      f"(R^T R differs from I by {err[bad[0]]:.3g})")


def _check_finite(path, names, values, what: str) -> None:
  values = np.asarray(values, np.float64).reshape(len(names), -1)
  bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
  if len(bad):
    raise FormatError(f"{path}: the {what} of {names[bad[0]]!r} has a NaN or "
                      f"infinite value ({len(bad)} of {len(names)} poses)")


def _checked(path, poses: "Poses") -> "Poses":
  """Every reader's result: names that stay inside the output folder,
  finite rotations that are rotations, finite positions and intrinsics."""
  for n in poses.names:
    atomic.safe_name(n, path, FormatError)
  _check_rotations(path, poses.r_wc, poses.names)
  _check_finite(path, poses.names, poses.p, "position")
  cam = poses.camera
  if cam is not None:
    params = np.asarray(cam.get("params", ()), np.float64)
    if (not np.all(np.isfinite(params)) or len(params) < 3
        or params[0] <= 0 or int(cam.get("width", 0)) <= 0
        or int(cam.get("height", 0)) <= 0):
      raise FormatError(f"{path}: camera {cam.get('model')} "
                        f"{cam.get('width')}x{cam.get('height')} params "
                        f"{params.tolist()}: not finite, positive "
                        "intrinsics")
  return poses


# --- transforms.json (instant-ngp / nerfstudio) -----------------------------

_DIST_KEYS = ("k1", "k2", "p1", "p2")


def _transforms_camera(d: dict, path) -> dict | None:
  w, h = d.get("w"), d.get("h")
  fx = d.get("fl_x")
  if fx is None and "camera_angle_x" in d and w:
    fx = 0.5 * float(w) / np.tan(0.5 * float(d["camera_angle_x"]))
  if fx is None or not w or not h:
    return None
  fy = d.get("fl_y", fx)
  if fy is None and "camera_angle_y" in d:
    fy = 0.5 * float(h) / np.tan(0.5 * float(d["camera_angle_y"]))
  cx, cy = d.get("cx", float(w) / 2), d.get("cy", float(h) / 2)
  model = d.get("camera_model", "OPENCV")
  base = [float(fx), float(fy), float(cx), float(cy)]
  if model == "OPENCV_FISHEYE":
    params = base + [float(d.get(k, 0.0)) for k in ("k1", "k2", "k3", "k4")]
  elif model in ("OPENCV", "PINHOLE"):
    dist = [float(d.get(k, 0.0)) for k in _DIST_KEYS]
    model, params = ("OPENCV", base + dist) if any(dist) else ("PINHOLE", base)
  else:
    raise FormatError(f"{path}: camera_model {model!r} is not supported "
                      "(OPENCV, OPENCV_FISHEYE, PINHOLE)")
  return {"model": model, "params": params, "width": int(w), "height": int(h)}


def read_transforms(path) -> Poses:
  path = pathlib.Path(path)
  if not path.exists():
    raise FormatError(f"{path}: no such file")
  try:
    d = json.loads(path.read_text())
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise FormatError(f"{path}: not valid JSON ({e})") from None
  frames = d.get("frames") if isinstance(d, dict) else None
  if not frames:
    raise FormatError(f"{path}: no \"frames\" list (not a transforms.json)")
  names, mats = [], []
  for k, f in enumerate(frames):
    try:
      m = np.asarray(f["transform_matrix"], np.float64)
      # file_path is relative to the JSON ("images/0001.jpg"); frames are
      # named by file stem, so the folder part is dropped.
      names.append(_stem(f["file_path"]).rsplit("/", 1)[-1])
    except (KeyError, TypeError, ValueError) as e:
      raise FormatError(f"{path}: frames[{k}] lacks file_path or "
                        f"transform_matrix ({e})") from None
    if m.shape not in ((4, 4), (3, 4)):
      raise FormatError(f"{path}: frames[{k}].transform_matrix has shape "
                        f"{m.shape}, expected 4x4")
    mats.append(m[:3])
  mats = np.stack(mats)
  _check_finite(path, names, mats, "transform_matrix")
  r_wc = geometry.opencv_from_opengl(mats[:, :, :3])
  return _checked(path, Poses(names, r_wc, mats[:, :, 3],
                              _transforms_camera(d, path)))


def write_transforms(path, poses: Poses, image_dir: str = "images",
                     suffix: str = ".jpg") -> None:
  """nerfstudio-style transforms.json (also read by instant-ngp)."""
  d = {}
  cam = poses.camera
  if cam is not None:
    fx, fy, cx, cy = cam["params"][:4]
    d.update({"w": cam["width"], "h": cam["height"], "fl_x": fx, "fl_y": fy,
              "cx": cx, "cy": cy,
              "camera_angle_x": 2 * float(np.arctan(cam["width"] / (2 * fx))),
              "camera_angle_y": 2 * float(np.arctan(cam["height"] / (2 * fy)))})
    if cam["model"] == "OPENCV":
      d.update(dict(zip(_DIST_KEYS, cam["params"][4:8])))
      d["camera_model"] = "OPENCV"
    elif cam["model"] == "OPENCV_FISHEYE":
      d.update(dict(zip(("k1", "k2", "k3", "k4"), cam["params"][4:8])))
      d["camera_model"] = "OPENCV_FISHEYE"
    elif cam["model"] in ("PINHOLE", "SIMPLE_PINHOLE"):
      if cam["model"] == "SIMPLE_PINHOLE":
        f, cx, cy = cam["params"]
        d.update({"fl_x": f, "fl_y": f, "cx": cx, "cy": cy})
      d["camera_model"] = "OPENCV"
    else:
      raise FormatError(f"{path}: camera model {cam['model']} has no "
                        "transforms.json form")
  frames = []
  for name, r, p in zip(poses.names, poses.r_wc, poses.p):
    m = np.eye(4)
    m[:3, :3] = geometry.opengl_from_opencv(r)
    m[:3, 3] = p
    frames.append({"file_path": f"{image_dir}/{name}{suffix}",
                   "transform_matrix": m.tolist()})
  d["frames"] = frames
  _atomic_text(pathlib.Path(path), json.dumps(d, indent=2))


# --- COLMAP models (read and written by pycolmap: scene.colmap_model) -------


def read_colmap(model_dir) -> Poses:
  """A COLMAP model folder: cameras/images(/points3D) as .txt or .bin."""
  d = pathlib.Path(model_dir)
  if not d.is_dir():
    raise FormatError(f"{d}: no such COLMAP model directory")
  binary = colmap_model.is_binary(d)
  if not binary and not (d / "images.txt").exists():
    raise FormatError(f"{d}: has neither images.txt nor images.bin (not a "
                      "COLMAP model)")
  try:
    model = colmap_model.read(d)
  except colmap_model.ColmapError as e:
    raise FormatError(str(e)) from None
  ids = model.camera_ids
  camera = model.cameras.get(ids[0]) if ids else None
  if len(set(ids)) > 1:
    camera = None  # several cameras: no single intrinsics to report
  r_wc = np.swapaxes(model.r_cw, -1, -2)
  p = geometry.center_from_colmap(model.r_cw, model.t)
  return _checked(d if binary else d / "images.txt",
                  Poses([_stem(n) for n in model.names], r_wc, p, camera,
                        model.points, model.colors))


def write_colmap(model_dir, poses: Poses, binary: bool = False,
                 suffix: str = ".jpg") -> None:
  """A COLMAP model with one camera and no 2D points (poses + 3D points)."""
  if poses.camera is None:
    raise FormatError(f"{model_dir}: a COLMAP model needs the camera "
                      "intrinsics")
  r_cw = np.swapaxes(poses.r_wc, -1, -2)
  pts = poses.points if poses.points is not None else np.zeros((0, 3))
  cols = poses.colors if poses.colors is not None else np.full(
      (len(pts), 3), 128, np.uint8)
  try:
    colmap_model.write(model_dir, [f"{n}{suffix}" for n in poses.names],
                       geometry.quat_from_matrix(r_cw),
                       geometry.colmap_t_from_center(r_cw, poses.p),
                       poses.camera, pts, cols, binary)
  except colmap_model.ColmapError as e:
    raise FormatError(str(e)) from None


# --- Cambridge Landmarks dataset_*.txt ---------------------------------------

_CAMBRIDGE_HEADER = ("Visual Landmark Dataset V1\n"
                     "ImageFile, Camera Position [X Y Z W P Q R]\n\n")


def read_cambridge(path) -> Poses:
  path = pathlib.Path(path)
  if not path.exists():
    raise FormatError(f"{path}: no such file")
  names, vals = [], []
  for k, line in enumerate(path.read_text().splitlines(), 1):
    f = line.split()
    if k <= 3 and (len(f) != 8 or not _is_float(f[1])):
      continue  # the three header lines
    if not f:
      continue
    if len(f) != 8:
      raise FormatError(f"{path}:{k}: {len(f)} fields, expected 8 "
                        "(image x y z qw qx qy qz)")
    try:
      vals.append([float(v) for v in f[1:]])
    except ValueError as e:
      raise FormatError(f"{path}:{k}: {e}") from None
    names.append(_stem(f[0]))
  if not names:
    raise FormatError(f"{path}: no poses (not a Cambridge dataset_*.txt?)")
  vals = np.asarray(vals)
  _check_finite(path, names, vals, "pose")
  r_wc = np.swapaxes(geometry.matrix_from_quat(vals[:, 3:]), -1, -2)
  return _checked(path, Poses(names, r_wc, vals[:, :3]))


def _is_float(s: str) -> bool:
  try:
    float(s)
    return True
  except ValueError:
    return False


def write_cambridge(path, poses: Poses, suffix: str = ".png") -> None:
  q = geometry.quat_from_matrix(np.swapaxes(poses.r_wc, -1, -2))
  body = "".join(
      f"{n}{suffix} " + " ".join(f"{v:.9g}" for v in (*p, *qq)) + "\n"
      for n, p, qq in zip(poses.names, poses.p, q))
  _atomic_text(pathlib.Path(path), _CAMBRIDGE_HEADER + body)


# --- 7-Scenes pose files -----------------------------------------------------

_SEVEN_SUFFIX = ".pose.txt"


def read_7scenes(folder) -> Poses:
  """Every `*.pose.txt` under folder; names are paths without `.pose.txt`."""
  folder = pathlib.Path(folder)
  if not folder.is_dir():
    raise FormatError(f"{folder}: no such directory")
  files = sorted(folder.rglob(f"*{_SEVEN_SUFFIX}"))
  if not files:
    raise FormatError(f"{folder}: no *{_SEVEN_SUFFIX} files (not 7-Scenes)")
  names, mats = [], []
  for f in files:
    try:
      m = np.loadtxt(f, dtype=np.float64)
    except ValueError as e:
      raise FormatError(f"{f}: {e}") from None
    if m.shape != (4, 4):
      raise FormatError(f"{f}: {m.shape} values, expected a 4x4 matrix")
    mats.append(m)
    rel = f.relative_to(folder).as_posix()
    names.append(rel[:-len(_SEVEN_SUFFIX)])
  mats = np.stack(mats)
  return _checked(folder, Poses(names, mats[:, :3, :3], mats[:, :3, 3]))


def write_7scenes(folder, poses: Poses) -> None:
  folder = pathlib.Path(folder)
  try:
    files = [labels.file_for(folder, n, _SEVEN_SUFFIX, folder)
             for n in poses.names]
  except labels.LabelsError as e:
    raise FormatError(str(e)) from None
  for f, r, p in zip(files, poses.r_wc, poses.p):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, p
    text = "\n".join("\t".join(f"{v:.9e}" for v in row) for row in m) + "\n"
    _atomic_text(f, text)


# --- any of them -------------------------------------------------------------

def read_poses(path) -> Poses:
  """Reads whichever format `path` holds (by suffix / folder contents)."""
  path = pathlib.Path(path)
  if not path.exists():
    raise FormatError(f"{path}: no such file or directory")
  if path.is_dir():
    if (path / "images.txt").exists() or (path / "images.bin").exists():
      return read_colmap(path)
    return read_7scenes(path)
  if path.suffix == ".json":
    return read_transforms(path)
  if path.suffix == ".txt":
    return read_cambridge(path)
  if path.suffix == ".csv":
    return read_labels(path)
  raise FormatError(f"{path}: unknown pose format (transforms .json, COLMAP "
                    "model folder, Cambridge .txt, 7-Scenes folder, posejax "
                    "labels .csv)")


def read_labels(path) -> Poses:
  """posejax's own labels/*.csv (e.g. a procedural capture's poses_gt.csv)."""
  try:
    names, rows = labels.read(path)
  except labels.LabelsError as e:
    raise FormatError(str(e)) from None
  r_wc, p = geometry.pose_from_label(rows)
  return _checked(path, Poses(names, r_wc, p))
