"""Dense model: plane sweep, consistency, and a textured model that renders
like the scene it was built from (real EGL rendering, tiny sizes)."""

import json
import pathlib
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

from posejax import geometry, imaging, ply, shards
from posejax.camera import Pinhole
from posejax.render import Renderer
from posejax.scene import labels
from posejax.synth import dense, dense_model, depth_fill, meshing, stereo

FRAME = Pinhole(96, 72, 70.0, 70.0, 48.0, 36.0)
SIZE = 64  # the tiny shard size


def _noise_texture(rng, size=256):
  """Multi-scale colour blobs: texture plane-sweep NCC can lock on to."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  img = np.zeros((size, size, 3))
  for cells in (4, 8, 16, 32):
    coarse = (rng.random((cells, cells, 3)) * 255).astype(np.uint8)
    img += np.asarray(Image.fromarray(coarse).resize(
        (size, size), Image.Resampling.BICUBIC), np.float64)
  img -= img.min()
  return (img / img.max() * 255).astype(np.uint8)


def room_scene(seed=0):
  """A 8 x 8 x 3 m room without a ceiling (open sky), textured walls/floor."""
  import pyrender  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  h = 4.0
  quads = [  # corners counter-clockwise seen from inside
      [(-h, h, 0), (h, h, 0), (h, h, 3), (-h, h, 3)],
      [(h, -h, 0), (-h, -h, 0), (-h, -h, 3), (h, -h, 3)],
      [(h, h, 0), (h, -h, 0), (h, -h, 3), (h, h, 3)],
      [(-h, -h, 0), (-h, h, 0), (-h, h, 3), (-h, -h, 3)],
      [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)],
  ]
  scene = pyrender.Scene(ambient_light=(1.0, 1.0, 1.0))
  prims = []
  for q in quads:
    tex = pyrender.Texture(source=_noise_texture(rng), source_channels="RGB")
    mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex,
                                             doubleSided=True)
    prims.append(pyrender.Primitive(
        positions=np.asarray(q, np.float32),
        texcoord_0=np.asarray([(0, 0), (1, 0), (1, 1), (0, 1)], np.float32),
        indices=np.asarray([[0, 1, 2], [0, 2, 3]], np.int32), material=mat))
  scene.add(pyrender.Mesh(prims))
  return scene


def ring_poses(n, offset_deg=0.0, radius=1.2):
  """Cameras on a ring at 1.5 m looking outwards, slightly down."""
  ang = np.deg2rad(np.arange(n) * 360.0 / n + offset_deg)
  p = np.stack([radius * np.cos(ang), radius * np.sin(ang),
                np.full(n, 1.5)], -1)
  # yaw = 0 looks along +y; looking along (cos a, sin a) is yaw = a - 90.
  pyr = np.stack([np.full(n, -8.0), np.rad2deg(ang) - 90.0, np.zeros(n)], -1)
  return geometry.matrix_from_euler(pyr), p


def make_room_dir(root: pathlib.Path) -> pathlib.Path:
  """A scene dir as prepare writes it: frames, labels, scene.json, shards."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  root.mkdir(parents=True)
  (root / "frames").mkdir()
  scene = room_scene()
  splits = {"train": ring_poses(16), "testA": ring_poses(4, 11.25 + 45)}
  with Renderer(FRAME) as r:
    for split, (r_wc, p) in splits.items():
      names = [f"{split}_{i:03d}" for i in range(len(p))]
      ims = []
      for name, rr, pp in zip(names, r_wc, p):
        rgb, _ = r.render(scene, rr, pp, flat=True)
        Image.fromarray(rgb).save(root / "frames" / f"{name}.jpg", quality=95)
        ims.append(imaging.square_image(rgb, SIZE))
      labels.write_poses(root / "labels" / f"{split}.csv", names, r_wc, p)
      shards.write_shard(root / "shards", split, 0, np.stack(ims),
                         geometry.label_from_pose(r_wc, p), names)
  # A sparse cloud on the surfaces, as SfM leaves in points.ply.
  rng = np.random.default_rng(2)
  wall = rng.uniform(-4, 4, 400)
  pts = np.stack([np.where(np.arange(400) % 2, 4.0, -4.0), wall,
                  rng.uniform(0, 3, 400)], -1)
  pts = np.concatenate([pts, pts[:, [1, 0, 2]]])
  ply.write(root / "points.ply", pts, np.full((len(pts), 3), 128, np.uint8))
  shards.write_manifest(root / "shards", {"train": 1, "testA": 1},
                        {"image_size": SIZE})
  meta = {"name": "room", "source": {"kind": "test"}, "preset": "tiny",
          "pinhole": FRAME.to_dict(), "shard_size": SIZE,
          "shard_camera": imaging.square_camera(FRAME, SIZE).to_dict(),
          "alignment": {"scale": 1.0, "metric": True}}
  (root / "scene.json").write_text(json.dumps(meta))
  return root


def room_with_dense(tmp_path_factory, surface: str | None = None
                    ) -> pathlib.Path:
  """One room scene with its tiny dense model per test session (the
  preset's surface, or `surface`'s in a copy of the scene)."""
  base = tmp_path_factory.getbasetemp()
  root = base / "room_scene"
  if not root.exists():
    make_room_dir(root)
  cfg = dense.PRESETS["tiny"]
  if surface is not None and surface != cfg.surface:
    cfg = dense.override(cfg, [f"surface={surface}"])
    other = base / f"room_scene_{surface}"
    if not other.exists():
      shutil.copytree(root, other, ignore=shutil.ignore_patterns(
          "dense", "dense.lock", "synth", "fidelity"))
    root = other
  if not dense.is_built(root):
    dense.build(root, cfg, progress=False)
  return root


@pytest.fixture(scope="module")
def room(tmp_path_factory):
  return room_with_dense(tmp_path_factory)


def test_sweep_recovers_plane_depth():
  """A textured plane 3 m away: the swept depth is within 2 % almost everywhere."""
  cam = Pinhole(64, 48, 50.0, 50.0, 32.0, 24.0)
  rng = np.random.default_rng(1)
  tex = _noise_texture(rng, 128).astype(np.float32).mean(-1) / 255.0
  z = 3.0

  def view(shift):  # camera translated by `shift` metres along x
    v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
    x = (u - cam.cx) / cam.fx * z + shift
    y = (v - cam.cy) / cam.fy * z
    iu = np.clip(((x + 2) / 4 * 127).astype(int), 0, 127)
    iv = np.clip(((y + 2) / 4 * 127).astype(int), 0, 127)
    return tex[iv, iu]

  ref = view(0.0)
  srcs = np.stack([view(0.3), view(-0.3)])
  rot = np.stack([np.eye(3)] * 2)
  trans = np.array([[-0.3, 0, 0], [0.3, 0, 0]])  # X_s = X_r - shift
  inv = np.linspace(1 / 10.0, 1 / 1.0, 48, dtype=np.float32)
  normals = np.tile([0.0, 0.0, 1.0], (48, 1)).astype(np.float32)
  depth, ncc, _ = stereo.sweep(jnp.asarray(ref), jnp.asarray(srcs),
                               jnp.asarray(rot, jnp.float32),
                               jnp.asarray(trans, jnp.float32),
                               jnp.asarray(normals), jnp.asarray(inv),
                               jnp.zeros(48, jnp.int32), cam=cam, window=5,
                               keep=1)
  depth = np.asarray(depth)[4:-4, 8:-8]
  assert np.mean(np.abs(depth - z) / z < 0.02) > 0.95
  assert np.median(np.asarray(ncc)) > 0.8


def test_consistency_confirms_true_depth_and_rejects_wrong():
  cam = Pinhole(48, 36, 40.0, 40.0, 24.0, 18.0)
  depth = np.full((36, 48), 4.0, np.float32)
  rot = np.eye(3)[None]
  trans = np.array([[-0.2, 0.0, 0.0]])
  args = dict(cam=cam, reproj_px=1.0, rel_depth=0.01)
  ok = np.asarray(stereo.consistent_count(
      jnp.asarray(depth), jnp.asarray(depth[None]),
      jnp.asarray(rot, jnp.float32), jnp.asarray(trans, jnp.float32), **args))
  bad = np.asarray(stereo.consistent_count(
      jnp.asarray(depth * 1.1), jnp.asarray(depth[None]),
      jnp.asarray(rot, jnp.float32), jnp.asarray(trans, jnp.float32), **args))
  # Pixels that leave the neighbour's image cannot be confirmed.
  assert ok[:, 6:].mean() > 0.99
  assert bad.max() == 0


@pytest.mark.parametrize("surface", ["fused", "views"])
def test_dense_model_renders_like_the_scene_at_held_out_poses(
    surface, tmp_path_factory):
  """Most pixels drawn, in the right colours, at poses between the frames."""
  room = room_with_dense(tmp_path_factory, surface)
  model = dense.load(room)
  assert model.meta["config"]["surface"] == surface
  assert model.num_faces <= dense.PRESETS["tiny"].max_faces
  for rgb, depth, item in render_at_testa(model.pyrender_scene(), room):
    covered = depth > 0
    # tiny: 64 px depth maps, 16 frames. The fused surface loses a voxel
    # or two at the frusta's edges (the walls' tops, seen by the frames'
    # top rows only): 0.84-0.86 against the per-view meshes' 0.88-0.92.
    assert covered.mean() > (0.8 if surface == "fused" else 0.85)
    err = np.abs(rgb.astype(float) - item["image"])[covered].mean()
    assert err < 30, f"mean abs colour error {err:.1f} at {item['name']}"


def render_at_testa(gl, root):
  """[(rgb, depth, real shard item)] of a pyrender scene (culled when it is
  a dense model's) at each testA pose of scene dir `root`."""
  meta = json.loads((root / "scene.json").read_text())
  cam = Pinhole.from_dict(meta["shard_camera"])
  real = shards.ShardedSplit(root / "shards", "testA")
  out = []
  with Renderer(cam) as r:
    for i in range(len(real)):
      item = real[i]
      r_wc, p = geometry.pose_from_label(item["pose"].astype(np.float64))
      dense_model.cull(gl, cam, r_wc, p)
      rgb, depth = r.render(gl, r_wc, p, flat=True)
      out.append((rgb, depth, item))
  return out


def test_frustum_culling_never_changes_a_photo(room):
  model = dense.load(room)
  gl = model.pyrender_scene(faces_per_cluster=500)
  assert len(gl.posejax_clusters) > 2
  cam = Pinhole.from_dict(json.loads((room / "scene.json").read_text())[
      "shard_camera"])
  r_wc, p = geometry.pose_from_label(
      shards.ShardedSplit(room / "shards", "testA").all_poses()
      .astype(np.float64))
  with Renderer(cam) as r:
    for rr, pp in zip(r_wc, p):
      visible = dense_model.cull(gl, cam, rr, pp)
      culled = r.render(gl, rr, pp, flat=True)
      for mesh, _ in gl.posejax_clusters:
        mesh.is_visible = True
      full = r.render(gl, rr, pp, flat=True)
      assert 0 < visible < len(gl.posejax_clusters)
      np.testing.assert_array_equal(culled[0], full[0])
      np.testing.assert_array_equal(culled[1], full[1])


def test_dense_points_lie_on_the_room_walls(room):
  model = dense.load(room)
  x, y, z = np.abs(model.points).T
  dist = np.minimum(np.minimum(np.abs(x - 4.0), np.abs(y - 4.0)),
                    model.points[:, 2])
  assert np.median(dist) < 0.05
  assert np.mean(dist < 0.2) > 0.9


def test_missing_frame_is_an_error_naming_it(tmp_path, room):
  import shutil  # pylint: disable=g-import-not-at-top
  broken = tmp_path / "broken"
  shutil.copytree(room, broken, ignore=shutil.ignore_patterns("dense"))
  (broken / "frames" / "train_003.jpg").unlink()
  with pytest.raises(dense.DenseError, match="train_003.jpg"):
    dense.build(broken, dense.PRESETS["tiny"], progress=False)
  assert not dense.is_built(broken)
  assert dense.main(["--scene_dir", str(tmp_path / "nowhere")]) == 1


def test_partial_build_does_not_look_complete(tmp_path):
  (tmp_path / "dense.tmp").mkdir()
  (tmp_path / "dense.tmp" / "dense.json").write_text("{}")
  assert not dense.is_built(tmp_path)
  with pytest.raises(dense.DenseError, match="no complete dense model"):
    dense.load(tmp_path)


def test_undistortion_maps_the_pinhole_onto_the_distorted_frame():
  pin = Pinhole(100, 80, 90.0, 90.0, 50.0, 40.0)
  assert imaging.undistort_map({"model": "PINHOLE", "width": 100,
                               "height": 80, "params": [90, 90, 50, 40]},
                              pin) is None
  cam = {"model": "OPENCV", "width": 104, "height": 84,
         "params": [92.0, 91.0, 52.0, 42.0, 0.06, -0.08, 0.0, 0.0]}
  remap = imaging.undistort_map(cam, pin)
  assert remap.shape == (80, 100, 2)
  # The principal ray is undistorted; off-axis pixels move outwards with k1.
  np.testing.assert_allclose(remap[40, 50], [52.0 + 0.5 * 92 / 90,
                                             42.0 + 0.5 * 91 / 90], atol=0.02)
  x = (remap[40, 99, 0] - 52.0) / 92.0
  assert x > (99.5 - 50.0) / 90.0


def _plane_depth(h=60, w=80):
  """Depth of a slanted plane: inverse depth affine in the pixel centres."""
  v, u = np.mgrid[0:h, 0:w] + 0.5
  return (1.0 / (0.2 + 0.002 * u + 0.001 * v)).astype(np.float32)


def test_planar_fill_closes_an_enclosed_hole_in_a_plane():
  truth = _plane_depth()
  depth = truth.copy()
  depth[20:35, 30:55] = 0.0  # 375 px of plaster the NCC rejected
  out = depth_fill.fill_planar(depth, tol=0.03, max_fraction=0.3)
  np.testing.assert_allclose(out[20:35, 30:55], truth[20:35, 30:55],
                             rtol=1e-4)
  np.testing.assert_array_equal(out[depth > 0], depth[depth > 0])


def test_planar_fill_leaves_sky_corners_and_large_holes():
  truth = _plane_depth()
  sky = truth.copy()
  sky[:10, 20:60] = 0.0  # touches the border: may be sky
  np.testing.assert_array_equal(depth_fill.fill_planar(sky, 0.03, 0.3), sky)
  corner = truth.copy()
  corner[:, 40:] *= 3.0  # two surfaces; the hole's rim spans both
  corner[20:35, 30:50] = 0.0
  out = depth_fill.fill_planar(corner, 0.03, 0.3)
  assert (out[20:35, 30:50] == 0).all()
  big = truth.copy()
  big[5:55, 5:75] = 0.0  # 73 % of the map
  np.testing.assert_array_equal(depth_fill.fill_planar(big, 0.03, 0.3), big)
  hole = truth.copy()
  hole[20:35, 30:55] = 0.0
  np.testing.assert_array_equal(depth_fill.fill_planar(hole, 0.0, 0.3), hole)


def test_mesh_cover_is_what_the_grid_mesh_draws():
  keep = np.ones((12, 16), bool)
  cover = meshing.mesh_cover(keep, 3)
  assert cover[:9, :15].all() and not cover[9:].any()  # last grid row is 9
  # Kept pixels off the grid's corners close no quad, so draw nothing.
  scatter = np.zeros((12, 16), bool)
  scatter[1::3, 1::3] = True
  assert not meshing.mesh_cover(scatter, 3).any()
  assert meshing.mesh_cover(scatter, 1) is scatter


def test_dense_cli_overrides_name_the_bad_setting(tmp_path, capsys):
  cfg = dense.override(dense.PRESETS["demo"],
                       ["dedupe_drawn=true", "plane_fill_tol=0", "fill_px=2"])
  assert cfg.dedupe_drawn is True and cfg.plane_fill_tol == 0.0
  assert cfg.fill_px == 2 and dense.PRESETS["demo"].fill_px == 4
  for bad in ("no_such=1", "fill_px=two", "dedupe_drawn=maybe", "fill_px"):
    assert dense.main(["--scene_dir", str(tmp_path), "--set", bad]) == 1
    assert bad.split("=")[0] in capsys.readouterr().err
  assert not (tmp_path / "dense").exists()


def test_dedupe_against_drawn_meshes_covers_at_least_as_much(
    tmp_path, tmp_path_factory):
  """dedupe_drawn keeps a surface wherever the earlier meshes leave it
  undrawn, so held-out views are covered at least as well."""
  room = room_with_dense(tmp_path_factory, "views")
  shutil.copytree(room, tmp_path / "room", ignore=shutil.ignore_patterns(
      "dense", "dense.lock", "synth", "fidelity"))
  drawn = dense.build(tmp_path / "room", dense.override(
      dense.PRESETS["tiny"], ["surface=views", "dedupe_drawn=true"]),
                      progress=False)
  assert drawn.meta["config"]["dedupe_drawn"] is True
  assert drawn.num_faces <= dense.PRESETS["tiny"].max_faces
  meta = json.loads((room / "scene.json").read_text())
  cam = Pinhole.from_dict(meta["shard_camera"])
  real = shards.ShardedSplit(room / "shards", "testA")
  cover = {}
  for name, model in (("default", dense.load(room)), ("drawn", drawn)):
    gl = model.pyrender_scene()
    with Renderer(cam) as r:
      cover[name] = []
      for i in range(len(real)):
        r_wc, p = geometry.pose_from_label(
            real[i]["pose"].astype(np.float64))
        dense_model.cull(gl, cam, r_wc, p)
        cover[name].append((r.render(gl, r_wc, p, flat=True)[1] > 0).mean())
  assert np.mean(cover["drawn"]) >= np.mean(cover["default"]) - 0.01
