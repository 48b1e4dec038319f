"""The PLY codec: its own layout read back exactly, any other PLY through
trimesh, and a bad file named."""

import numpy as np
import pytest

from posejax import ply


def _cloud(n=50, seed=0):
  rng = np.random.default_rng(seed)
  return (rng.normal(size=(n, 3)).astype(np.float32),
          rng.integers(0, 256, (n, 3)).astype(np.uint8))


def test_round_trip_is_exact_and_others_can_read_it(tmp_path):
  xyz, rgb = _cloud()
  ply.write(tmp_path / "p.ply", xyz, rgb)
  x2, c2 = ply.read(tmp_path / "p.ply")
  np.testing.assert_array_equal(x2, xyz)
  np.testing.assert_array_equal(c2, rgb)
  import trimesh  # pylint: disable=g-import-not-at-top
  cloud = trimesh.load(tmp_path / "p.ply", process=False)
  np.testing.assert_allclose(cloud.vertices, xyz)
  assert [p.name for p in tmp_path.iterdir()] == ["p.ply"]  # no temporary left


def test_reads_a_ply_in_another_layout(tmp_path):
  import trimesh  # pylint: disable=g-import-not-at-top
  xyz, rgb = _cloud(seed=1)
  rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], 1)
  trimesh.PointCloud(xyz.astype(np.float64), colors=rgba).export(
      tmp_path / "f64.ply")  # float64 with alpha, as trimesh writes
  x2, c2 = ply.read(tmp_path / "f64.ply")
  np.testing.assert_allclose(x2, xyz, atol=1e-6)
  np.testing.assert_array_equal(c2, rgb)
  trimesh.creation.box().export(tmp_path / "mesh.ply", encoding="ascii")
  verts, grey = ply.read(tmp_path / "mesh.ply")  # a mesh's vertices, no colours
  assert verts.shape == (8, 3) and grey.shape == (8, 3)


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"solid cube\n", "not a PLY file"),
])
def test_a_bad_file_is_named(tmp_path, content, message):
  path = tmp_path / "points.ply"
  if content is not None:
    path.write_bytes(content)
  with pytest.raises(ply.PlyError, match=message) as e:
    ply.read(path)
  assert str(path) in str(e.value)


def test_a_truncated_file_is_named(tmp_path):
  xyz, rgb = _cloud()
  ply.write(tmp_path / "p.ply", xyz, rgb)
  data = (tmp_path / "p.ply").read_bytes()
  (tmp_path / "p.ply").write_bytes(data[:-10])
  with pytest.raises(ply.PlyError, match="truncated"):
    ply.read(tmp_path / "p.ply")


def test_read_points_subsamples_the_same_way_and_names_the_callers_error(
    tmp_path):
  xyz, rgb = _cloud(n=500)
  ply.write(tmp_path / "p.ply", xyz, rgb)
  full, colours = ply.read_points(tmp_path / "p.ply")
  assert full.dtype == np.float64 and colours.dtype == np.uint8
  np.testing.assert_array_equal(full, xyz)
  a, ca = ply.read_points(tmp_path / "p.ply", max_points=100)
  b, _ = ply.read_points(tmp_path / "p.ply", max_points=100)
  assert a.shape == (100, 3) and ca.shape == (100, 3)
  np.testing.assert_array_equal(a, b)  # a figure redraws the same points
  # Each point keeps its own colour.
  rows = {tuple(x): tuple(c) for x, c in zip(full, colours)}
  assert all(rows[tuple(x)] == tuple(c) for x, c in zip(a, ca))

  class MineError(ValueError):
    pass

  with pytest.raises(MineError, match="missing.ply: no such file"):
    ply.read_points(tmp_path / "missing.ply", error=MineError)
