"""The fused dense surface: one TSDF surface from every depth map, free
space carving a view's wrong depth, each face textured by a view that sees
it, and leave-one-out re-texturing (real EGL rendering, tiny sizes)."""

import numpy as np
import pytest

from posejax import geometry
from posejax.camera import Pinhole
from posejax.synth import dense, fusion, meshing, stereo_views, texturing

from test_dense import room_with_dense  # pylint: disable=g-bad-import-order

CAM = Pinhole(48, 36, 40.0, 40.0, 24.0, 18.0)


def _views(r_wc, p, cam=CAM):
  n = len(p)
  return stereo_views.Views([f"v{i}" for i in range(n)], cam,
                            np.zeros((n, cam.height, cam.width), np.float32),
                            np.zeros((n, cam.height, cam.width, 3), np.uint8),
                            np.asarray(r_wc, np.float64),
                            np.asarray(p, np.float64), [], None)


def _wall_views(n=5):
  """Cameras at y = 0 looking along +y at the wall y = 3 (yaw 0)."""
  p = np.stack([np.linspace(-0.8, 0.8, n), np.zeros(n), np.full(n, 1.5)], -1)
  r_wc = geometry.matrix_from_euler(np.zeros((n, 3)))
  return r_wc, p


def _wall_depth(r_wc, p, cam=CAM, wall_y=3.0):
  """Depth of the plane y = wall_y seen from each camera."""
  v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
  rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                   np.ones_like(u)], -1)
  out = []
  for r, c in zip(r_wc, p):
    d_w = rays @ r.T  # world direction per unit camera depth
    out.append((wall_y - c[1]) / d_w[..., 1])
  return np.stack(out).astype(np.float32)


def _fuse(views, depths, voxel=0.05):
  bounds = fusion.surface_bounds(views, depths)
  origin, shape = fusion.grid_for(bounds, voxel)
  volume = fusion.integrate(views, depths, origin, shape, voxel, 0.03)
  return fusion.extract(volume, min_weight=2)


def test_fused_surface_lies_on_the_wall_and_faces_the_cameras():
  r_wc, p = _wall_views()
  views = _views(r_wc, p)
  verts, faces = _fuse(views, _wall_depth(r_wc, p))
  assert len(faces) > 100
  assert np.abs(verts[:, 1] - 3.0).max() < 0.05  # a voxel
  a, b, c = (verts[faces[:, k]] for k in range(3))
  normal = np.cross(b - a, c - a)
  # Counter-clockwise seen from the cameras' side: normals point to -y.
  assert (normal[:, 1] < 0).mean() > 0.99


def test_free_space_carves_one_views_wrong_depth():
  """A fin: one view puts a patch 1 m in front of the wall. The others see
  the wall through that space, so the fused surface has nothing there."""
  r_wc, p = _wall_views(7)
  depths = _wall_depth(r_wc, p)
  depths[3, 10:26, 16:32] = 2.0  # wrong: the wall is 3 m away
  views = _views(r_wc, p)
  verts, _ = _fuse(views, depths)
  fin = (verts[:, 1] < 2.5)
  assert fin.sum() == 0, f"{fin.sum()} vertices of the wrong depth survive"
  # Per-view meshes keep the fin: that is what fusion is for.
  keep = np.ones(depths.shape[1:], bool)
  v3, _, _ = meshing.grid_mesh(depths[3], keep, CAM, r_wc[3], p[3], 1, 0.1)
  assert (v3[:, 1] < 2.5).sum() > 50


def test_every_face_is_textured_by_a_view_that_sees_it():
  r_wc, p = _wall_views()
  views = _views(r_wc, p)
  verts, faces = _fuse(views, _wall_depth(r_wc, p))
  seen = texturing.surface_depths(verts, faces, views)
  ranking = texturing.rank_views(verts, faces, views, seen, 0.2, 0.03)
  owner = texturing.owners(ranking)
  assert (owner >= 0).mean() > 0.9
  meshes = texturing.per_view_meshes(verts, faces, owner, CAM, r_wc, p)
  for verts_i, uv, faces_i in meshes:
    assert ((uv >= 0) & (uv <= 1)).all()  # inside that view's texture
  assert sum(len(m[2]) for m in meshes) == (owner >= 0).sum()
  # Leaving the first choice out falls back on the runner-up, never on it.
  again = texturing.owners(ranking, leave_out=2)
  assert not (again == 2).any()
  assert (again >= 0).sum() >= 0.9 * (owner >= 0).sum()


@pytest.fixture(scope="module")
def fused_room(tmp_path_factory):
  return dense.load(room_with_dense(tmp_path_factory, "fused"))


def test_fused_room_lies_on_the_true_walls(fused_room, tmp_path_factory):
  """At the held-out poses the fused surface's depth is the true room's
  (rendered from the room itself) on nearly every pixel it draws, and no
  further from it than the per-view meshes'."""
  from test_dense import render_at_testa, room_scene  # pylint: disable=g-import-not-at-top
  root = fused_room.root.parent
  truth = [d for _, d, _ in render_at_testa(room_scene(), root)]
  errors = {}
  for name, model in (("fused", fused_room), ("views", dense.load(
      room_with_dense(tmp_path_factory, "views")))):
    rel = []
    for (_, got, _), true in zip(render_at_testa(model.pyrender_scene(), root),
                                 truth):
      ok = (got > 0) & (true > 0)
      rel.append(np.abs(got[ok] - true[ok]) / true[ok])
    errors[name] = np.concatenate(rel)
  # Measured: fused 0.82 % median, 89.7 % within 3 %; views 0.90 %, 87.9 %.
  assert np.mean(errors["fused"] < 0.03) > 0.85
  assert np.median(errors["fused"]) <= np.median(errors["views"])


def test_leave_out_drops_the_frames_texture_and_keeps_the_surface(
    fused_room, tmp_path_factory):
  name = fused_room.names[5]
  k = fused_room.names.index(name)
  without = fused_room.leave_out(name)
  assert without.face_start[k + 1] == without.face_start[k]
  assert without.num_faces >= 0.9 * fused_room.num_faces
  # Per-view meshes: the frame's own mesh goes, the others stay as they are.
  views_model = dense.load(room_with_dense(tmp_path_factory, "views"))
  k = views_model.names.index(name)
  own = views_model.face_start[k + 1] - views_model.face_start[k]
  lost = views_model.leave_out(name)
  assert lost.num_faces == views_model.num_faces - own
  assert without.root == fused_room.root
  with pytest.raises(dense.DenseError, match="no_such_frame"):
    fused_room.leave_out("no_such_frame")


def test_unknown_surface_is_refused_by_name(tmp_path_factory):
  root = room_with_dense(tmp_path_factory, "fused")
  cfg = dense.override(dense.PRESETS["tiny"], ["surface=poisson"])
  with pytest.raises(dense.DenseError, match="poisson"):
    dense.build(root, cfg, progress=False)
  assert dense.is_built(root)  # the complete model is left as it was
