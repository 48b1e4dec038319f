"""Pose file formats: every writer's output reads back to the same poses."""

import dataclasses
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from posejax import camera
from posejax import geometry
from posejax.scene import formats


def _poses(n=7, seed=0, camera=True):
  rng = np.random.default_rng(seed)
  cam = {"model": "OPENCV", "width": 640, "height": 480,
         "params": [500.0, 502.0, 320.5, 241.0, 0.01, -0.02, 0.001, 0.0005]}
  return formats.Poses([f"frame_{i:06d}" for i in range(n)],
                       geometry.random_rotations(n, rng),
                       rng.normal(size=(n, 3)) * 5,
                       cam if camera else None,
                       rng.normal(size=(20, 3)),
                       rng.integers(0, 256, (20, 3)).astype(np.uint8))


def _same(a: formats.Poses, b: formats.Poses, tol=1e-6):
  assert a.names == b.names
  assert np.abs(a.p - b.p).max() < tol
  assert geometry.rotation_error_deg(a.r_wc, b.r_wc).max() < 1e-4


def test_transforms_json_round_trip(tmp_path):
  poses = _poses()
  formats.write_transforms(tmp_path / "transforms.json", poses)
  back = formats.read_transforms(tmp_path / "transforms.json")
  _same(poses, back)
  assert back.camera["model"] == "OPENCV"
  np.testing.assert_allclose(back.camera["params"], poses.camera["params"])


def test_transforms_json_is_opengl_camera_to_world(tmp_path):
  # A camera at (1, 2, 3) looking along world +y: OpenGL's -z is forward.
  r_wc = camera.look_at([1.0, 2.0, 3.0], [1.0, 5.0, 3.0])
  poses = formats.Poses(["a"], r_wc[None], np.array([[1.0, 2.0, 3.0]]))
  formats.write_transforms(tmp_path / "t.json", poses)
  m = np.array(json.loads((tmp_path / "t.json").read_text())
               ["frames"][0]["transform_matrix"])
  np.testing.assert_allclose(m[:3, 3], [1, 2, 3])
  np.testing.assert_allclose(-m[:3, 2], [0, 1, 0], atol=1e-12)  # forward
  np.testing.assert_allclose(m[:3, 1], [0, 0, 1], atol=1e-12)   # image up


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_model_round_trip(tmp_path, binary):
  poses = _poses()
  formats.write_colmap(tmp_path / "model", poses, binary=binary)
  back = formats.read_colmap(tmp_path / "model")
  _same(poses, back, 1e-9)
  assert back.camera == poses.camera
  np.testing.assert_allclose(back.points, poses.points)
  np.testing.assert_array_equal(back.colors, poses.colors)


def test_colmap_files_keep_qw_non_negative_and_poses_alone_read(tmp_path):
  """Files carry geometry's quaternion, qw >= 0 (docs/conventions.md), and
  a model without points3D (poses only) still reads."""
  poses = _poses(n=40)
  formats.write_colmap(tmp_path / "model", poses)
  text = (tmp_path / "model" / "images.txt").read_text()
  rows = [ln.split() for ln in text.splitlines()
          if ln and not ln.startswith("#")]
  assert len(rows) == 40 and min(float(r[1]) for r in rows) >= 0
  (tmp_path / "model" / "points3D.txt").unlink()
  back = formats.read_colmap(tmp_path / "model")
  _same(poses, back, 1e-9)
  assert back.points is None


def test_colmap_quaternions_are_normalized_and_spaced_names_refused(tmp_path):
  """A file's quaternion of norm 1.001 reads as its rotation (geometry
  normalizes it), and a name COLMAP would cut at its space is refused."""
  poses = _poses(n=5)
  formats.write_colmap(tmp_path / "model", poses)
  images = tmp_path / "model" / "images.txt"
  lines = images.read_text().splitlines()
  for k, line in enumerate(lines):
    f = line.split()
    if line and not line.startswith("#") and len(f) >= 10:
      f[1:5] = [repr(float(v) * 1.001) for v in f[1:5]]
      lines[k] = " ".join(f)
  images.write_text("\n".join(lines) + "\n")
  _same(poses, formats.read_colmap(tmp_path / "model"), 1e-9)
  spaced = dataclasses.replace(poses, names=["a b"] + poses.names[1:])
  with pytest.raises(formats.FormatError, match="names with spaces"):
    formats.write_colmap(tmp_path / "spaced", spaced)
  assert not (tmp_path / "spaced").exists()


@pytest.mark.parametrize("binary", [False, True])
def test_a_broken_colmap_model_names_its_file_or_folder(tmp_path, binary):
  model = tmp_path / "model"
  formats.write_colmap(model, _poses(), binary=binary)
  ext = ".bin" if binary else ".txt"
  images = model / f"images{ext}"
  if binary:
    images.write_bytes(images.read_bytes()[:60])  # torn mid-record
  else:
    images.write_text(images.read_text().replace("\n1 ", "\n1 x ", 1))
  with pytest.raises(formats.FormatError, match=re.escape(
      f"{model}: corrupt or unsupported COLMAP")):
    formats.read_colmap(model)
  (model / f"cameras{ext}").unlink()
  with pytest.raises(formats.FormatError,
                     match=re.escape(f"{model / ('cameras' + ext)}: no such")):
    formats.read_colmap(model)


_PYCOLMAP_READ = """
import sys, json, pycolmap
rec = pycolmap.Reconstruction(sys.argv[1])
out = {}
for i in rec.images:
  im = rec.images[i]
  out[im.name] = im.projection_center().tolist()
print(json.dumps({"centres": out, "points": rec.num_points3D(),
                  "model": rec.cameras[1].model.name}))
"""


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_model_is_read_by_pycolmap(tmp_path, binary):
  """What we write is a COLMAP model COLMAP itself accepts (own process:
  pycolmap stays out of the test process)."""
  poses = _poses()
  formats.write_colmap(tmp_path / "model", poses, binary=binary)
  res = subprocess.run([sys.executable, "-c", _PYCOLMAP_READ,
                        str(tmp_path / "model")], capture_output=True,
                       text=True, check=True)
  got = json.loads(res.stdout.strip().splitlines()[-1])
  assert got["points"] == len(poses.points)
  assert got["model"] == "OPENCV"
  for name, p in zip(poses.names, poses.p):
    np.testing.assert_allclose(got["centres"][f"{name}.jpg"], p, atol=1e-9)


def test_cambridge_round_trip_and_layout(tmp_path):
  poses = _poses(camera=False)
  path = tmp_path / "dataset_train.txt"
  formats.write_cambridge(path, poses)
  back = formats.read_cambridge(path)
  _same(poses, back, 1e-6)
  lines = path.read_text().splitlines()
  assert lines[0] == "Visual Landmark Dataset V1"
  # Row: image, camera centre, then R_CW as wxyz with qw >= 0.
  f = lines[3].split()
  np.testing.assert_allclose([float(v) for v in f[1:4]], poses.p[0],
                             rtol=1e-7)
  q = geometry.quat_from_matrix(poses.r_wc[0].T)
  np.testing.assert_allclose([float(v) for v in f[4:]], q, atol=1e-8)


def test_7scenes_round_trip(tmp_path):
  poses = _poses(camera=False)
  poses.names = [f"seq-01/frame-{i:06d}" for i in range(len(poses.names))]
  formats.write_7scenes(tmp_path / "scene", poses)
  assert (tmp_path / "scene/seq-01/frame-000000.pose.txt").exists()
  back = formats.read_7scenes(tmp_path / "scene")
  _same(poses, back, 1e-7)


@pytest.mark.parametrize("name", ["../escaped", "/tmp/abs", "a/../../b", ""])
def test_7scenes_refuses_names_that_leave_the_folder(tmp_path, name):
  """Names come from the user's files; none may write outside (issue 17.7)."""
  poses = _poses(camera=False)
  poses.names = [name] + poses.names[1:]
  with pytest.raises(formats.FormatError, match="not a relative name"):
    formats.write_7scenes(tmp_path / "scene", poses)
  assert not list(tmp_path.rglob("*.pose.txt"))

def test_read_poses_detects_the_format(tmp_path):
  poses = _poses()
  formats.write_transforms(tmp_path / "t.json", poses)
  formats.write_colmap(tmp_path / "colmap", poses)
  formats.write_cambridge(tmp_path / "dataset_test.txt", poses)
  formats.write_7scenes(tmp_path / "seven", poses)
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  labels.write_poses(tmp_path / "poses_gt.csv", poses.names, poses.r_wc,
                     poses.p)
  for p in ("t.json", "colmap", "dataset_test.txt", "seven", "poses_gt.csv"):
    _same(poses, formats.read_poses(tmp_path / p), 1e-6)


def test_bad_files_name_the_file_and_problem(tmp_path):
  bad = tmp_path / "t.json"
  bad.write_text("{not json")
  with pytest.raises(formats.FormatError, match="t.json: not valid JSON"):
    formats.read_transforms(bad)
  bad.write_text(json.dumps({"frames": [{"file_path": "a.jpg",
                                         "transform_matrix": [[2, 0, 0, 0],
                                                              [0, 1, 0, 0],
                                                              [0, 0, 1, 0],
                                                              [0, 0, 0, 1]]}]}))
  with pytest.raises(formats.FormatError, match="not a rotation"):
    formats.read_transforms(bad)
  cam = tmp_path / "d.txt"
  cam.write_text("h1\nh2\n\nimg.png 1 2 3 1 0 0\n")
  with pytest.raises(formats.FormatError, match="d.txt:4: 7 fields"):
    formats.read_cambridge(cam)
  with pytest.raises(formats.FormatError, match="no such"):
    formats.read_poses(tmp_path / "missing.json")
  (tmp_path / "empty").mkdir()
  with pytest.raises(formats.FormatError, match="not 7-Scenes"):
    formats.read_poses(tmp_path / "empty")
