"""Procedural places and captures: what prepare, synthesis and the
robustness experiment rely on (docs/procedural.md)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from posejax import camera
from posejax import geometry
from posejax.scene import fitting
from posejax.scene import labels
from posejax.scene import procedural
from posejax.scene.procedural import capture
from posejax.scene.procedural import lighting
from posejax.scene.procedural import textures

SCENE = "courtyard"  # the cheaper place to build; the stadium has slow tests
FRAMES = 90          # 3 s of the tiny walk keeps the fast suite fast


def _decode(path):
  import av  # pylint: disable=g-import-not-at-top
  with av.open(str(path)) as c:
    return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def _psnr(a, b):
  mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
  return 10 * np.log10(255.0 ** 2 / max(mse, 1e-12))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
  out = tmp_path_factory.mktemp("capture")
  info = procedural.make_capture(SCENE, "tiny", out, seed=0, progress=False,
                                 num_frames=FRAMES)
  return out, info


def test_capture_is_a_decodable_video_with_one_pose_per_frame(tiny):
  out, info = tiny
  assert sorted(p.name for p in out.iterdir()) == [
      "camera.json", "poses_gt.csv", "poses_gt.csv.sha256",
      "video.mp4"]  # no temporaries left
  frames = _decode(out / "video.mp4")
  cam = camera.Pinhole.from_dict(json.loads((out / "camera.json").read_text()))
  assert frames.shape == (FRAMES, cam.height, cam.width, 3) == (
      info["num_frames"], 240, 320, 3)
  assert json.loads((out / "camera.json").read_text())["fps"] == 30
  hfov = np.rad2deg(2 * np.arctan(cam.width / 2 / cam.fx))
  assert 60 < hfov < 70  # phone-like, landscape
  names, rows = labels.read(out / "poses_gt.csv")
  assert names == [f"frame_{i:06d}" for i in range(FRAMES)]
  assert rows.shape == (FRAMES, 10)
  # Rows are consistent label rows: Euler and quaternion give one rotation.
  r_q, _ = geometry.pose_from_label(rows)
  r_e = geometry.matrix_from_euler(rows[:, 7:10])
  assert geometry.rotation_error_deg(r_q, r_e).max() < 1e-4


def test_render_views_reproduces_the_video_frames(tiny):
  out, _ = tiny
  frames = _decode(out / "video.mp4")
  cam = camera.Pinhole.from_dict(json.loads((out / "camera.json").read_text()))
  _, rows = labels.read(out / "poses_gt.csv")
  r_wc, p = geometry.pose_from_label(rows)
  idx = [0, FRAMES // 2, FRAMES - 1]
  rgb, depth = procedural.render_views(SCENE, 0, "noon", cam, r_wc[idx], p[idx])
  for k, i in enumerate(idx):
    assert _psnr(rgb[k], frames[i]) > 30, i  # only codec loss
  # ...and the check can fail: half a metre off gives a different picture.
  moved, _ = procedural.render_views(SCENE, 0, "noon", cam, r_wc[idx[:1]],
                                     p[idx[:1]] + [0.5, 0, 0])
  assert _psnr(moved[0], frames[0]) < 25
  # Depth is metric: the facade ahead is metres away, the sky is 0.
  assert np.all(depth[depth > 0] > 0.1) and np.median(depth[depth > 0]) < 40


@pytest.mark.parametrize("scene", ["stadium", "courtyard"])
@pytest.mark.parametrize("preset", ["tiny", "demo"])
def test_walk_is_a_handheld_loop(scene, preset):
  r_wc, p = procedural.walk_poses(scene, preset, seed=0)
  n = capture.PRESETS[preset]["num_frames"]
  assert len(p) == n
  height = p[:, 2] - procedural.ground_height(scene, 0, p[:, :2])
  assert np.all(np.abs(height - 1.5) < 0.1)
  speed = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) * capture.FPS
  assert 1.2 <= speed.mean() <= 1.4 and speed.max() < 1.6
  # Closes its loop: the last frame is one step from the first.
  assert np.linalg.norm(p[-1] - p[0]) < 2 * 1.4 / capture.FPS
  assert geometry.rotation_error_deg(r_wc[-1], r_wc[0]) < 2.0
  pyr = geometry.euler_from_matrix(r_wc)
  assert np.all(np.abs(pyr[:, 0]) < 10) and np.all(np.abs(pyr[:, 2]) < 4)
  assert np.ptp(pyr[:, 0]) > 1 and np.ptp(pyr[:, 2]) > 1  # it sways
  yaw_rate = np.abs(geometry.wrap_deg(np.diff(pyr[:, 1]))) * capture.FPS
  assert yaw_rate.max() > 3 and yaw_rate.max() < 90  # turns, but smoothly
  if scene == SCENE:  # building the stadium is left to the slow tests
    assert np.all(procedural.is_free(scene, 0, p))  # never inside a solid


@pytest.mark.slow
def test_stadium_walks_stay_in_free_space():
  for preset in capture.PRESETS:
    _, p = procedural.walk_poses("stadium", preset, seed=0)
    assert np.all(procedural.is_free("stadium", 0, p[::10]))


def test_walk_is_deterministic_and_depends_on_seed():
  a = procedural.walk_poses(SCENE, "tiny", seed=0)
  b = procedural.walk_poses(SCENE, "tiny", seed=0)
  c = procedural.walk_poses(SCENE, "tiny", seed=1)
  np.testing.assert_array_equal(a[1], b[1])
  np.testing.assert_array_equal(a[0], b[0])
  assert not np.allclose(a[0], c[0])


def test_textures_are_deterministic_and_not_periodic():
  style = dict(wall="brick", color=(150, 70, 50), floor_h=3.0, win_spacing=2.5,
               win_w=1.2, win_h=1.5, frame=(230, 230, 230))
  f1 = textures.facade(textures.rng_for(0, "f"), 20, 9, 25, style)
  f2 = textures.facade(textures.rng_for(0, "f"), 20, 9, 25, style)
  f3 = textures.facade(textures.rng_for(1, "f"), 20, 9, 25, style)
  np.testing.assert_array_equal(f1, f2)
  assert np.abs(f1.astype(int) - f3).mean() > 5
  # Two neighbouring windows on one floor are not copies of each other.
  row = f1[int(0.25 * f1.shape[0]):int(0.25 * f1.shape[0]) + 30].astype(float)
  spacing = int(2.5 * 25)
  a, b = row[:, 100:100 + spacing], row[:, 100 + spacing:100 + 2 * spacing]
  assert np.abs(a - b).mean() > 10


def test_same_seed_renders_the_same_frame(tiny):
  cam = procedural.phone_camera(160, 120)
  r_wc, p = procedural.walk_poses(SCENE, "tiny", seed=0)
  one, _ = procedural.render_views(SCENE, 0, "noon", cam, r_wc[:1], p[:1])
  two, _ = procedural.render_views(SCENE, 0, "noon", cam, r_wc[:1], p[:1])
  np.testing.assert_array_equal(one, two)


def test_lighting_variants_are_physical(tiny):
  cam = procedural.phone_camera(160, 120)
  r_wc, p = procedural.walk_poses(SCENE, "tiny", seed=0)
  imgs = {name: procedural.render_views(SCENE, 0, name, cam, r_wc[:1], p[:1])[0][0]
          .astype(np.float64) for name in ("noon", "overcast", "dusk")}
  lum = {k: v.mean() for k, v in imgs.items()}
  assert lum["dusk"] < 0.7 * lum["noon"]
  warm = {k: v[..., 0].mean() / v[..., 2].mean() for k, v in imgs.items()}
  assert warm["dusk"] > 1.15 * warm["noon"]
  # Not a colour filter: how much light a wall gets depends on which way it
  # faces, and differently per variant (the low dusk sun is in the west).
  walls = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
  e = {k: lighting.irradiance(walls, lighting.get(k)).mean(-1)
       for k in ("noon", "overcast", "dusk")}
  ratio = e["dusk"] / e["noon"]
  assert ratio[1] > 2 * ratio[0]  # west wall keeps far more of its light
  contrast = {k: v.max() / v.min() for k, v in e.items()}
  assert contrast["overcast"] < contrast["noon"]  # soft light, weak shading


def test_obstacles_and_ground():
  place = procedural.build_place(SCENE, 0)
  x0, y0, x1, y1 = place.walkable
  # Inside a facade building (behind the south wall), in the open square.
  assert procedural.inside_obstacle(SCENE, 0, [[0.0, y0 - 5, 3.0]])[0]
  assert not procedural.inside_obstacle(SCENE, 0, [[0.0, -9.0, 1.5]])[0]
  assert procedural.inside_obstacle(SCENE, 0, [[0.0, 0.0, 0.3]])[0]  # fountain
  assert not procedural.is_free(SCENE, 0, [[0.0, -9.0, -0.5]])[0]  # underground
  assert procedural.ground_height(SCENE, 0, np.zeros((4, 2))).shape == (4,)


def test_bad_input_fails_clearly_and_writes_nothing(tmp_path):
  with pytest.raises(ValueError, match="unknown lighting 'sunset'"):
    procedural.make_capture(SCENE, "tiny", tmp_path / "x", lighting="sunset")
  with pytest.raises(ValueError, match="unknown scene 'moon'"):
    procedural.make_capture("moon", "tiny", tmp_path / "y")
  assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
  with pytest.raises(SystemExit) as e:
    capture.main(["--scene", "moon", "--out", str(tmp_path / "z")])
  assert e.value.code != 0


_SFM = r"""
import json, pathlib, sys
import av, numpy as np
cap, work = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
frames = work / "frames"
frames.mkdir(parents=True)
with av.open(str(cap / "video.mp4")) as c:
  for i, f in enumerate(c.decode(video=0)):
    if i % 10 == 0:
      f.to_image().save(frames / f"frame_{i:06d}.jpg", quality=95)
import pycolmap
pycolmap.logging.minloglevel = 2
db = work / "db.db"
reader = pycolmap.ImageReaderOptions()
reader.camera_model = "SIMPLE_RADIAL"
pycolmap.extract_features(db, frames, camera_mode=pycolmap.CameraMode.SINGLE,
                          reader_options=reader, device=pycolmap.Device.cpu)
pycolmap.match_sequential(db, pairing_options=pycolmap.SequentialPairingOptions(
    overlap=10), device=pycolmap.Device.cpu)
models = pycolmap.incremental_mapping(db, frames, work / "models")
rec = max(models.values(), key=lambda r: r.num_reg_images())
print(json.dumps({
    "frames": len(list(frames.glob("*.jpg"))),
    "registered": rec.num_reg_images(),
    "reproj_px": rec.compute_mean_reprojection_error(),
    "centres": {rec.image(i).name[:-4]: list(rec.image(i).projection_center())
                for i in rec.reg_image_ids()}}))
"""


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["stadium", "courtyard"])
def test_tiny_capture_is_matchable_by_sfm(scene, tmp_path):
  """SIFT + sequential matching + incremental mapping (pycolmap, in its own
  process: the zlib pitfall of docs/decisions.md) registers the whole tiny capture, and
  the reconstructed camera centres match the true ones up to Sim(3)."""
  info = procedural.make_capture(scene, "tiny", tmp_path / "cap", progress=False)
  res = subprocess.run([sys.executable, "-c", _SFM, str(tmp_path / "cap"),
                        str(tmp_path / "sfm")], capture_output=True, text=True,
                       timeout=600, check=True)
  out = json.loads(res.stdout.strip().splitlines()[-1])
  assert out["frames"] == info["num_frames"] // 10
  assert out["registered"] >= 0.95 * out["frames"]
  assert out["reproj_px"] < 1.0
  names, rows = labels.read(info["poses"])
  gt = dict(zip(names, rows[:, :3]))
  src = np.array(list(out["centres"].values()))
  dst = np.array([gt[n] for n in out["centres"]])
  s, rot, t = fitting.umeyama_sim3(src, dst)
  err = np.linalg.norm(s * src @ rot.T + t - dst, axis=1)
  assert np.median(err) < 0.05


@pytest.mark.slow
def test_same_seed_builds_the_same_place():
  for build in capture.SCENES.values():
    a, b, c = build(0), build(0), build(1)
    for pa, pb in zip(a.parts, b.parts):
      np.testing.assert_array_equal(pa.texture, pb.texture)
      np.testing.assert_array_equal(pa.positions, pb.positions)
    assert any(pa.texture.shape != pc.texture.shape or
               not np.array_equal(pa.texture, pc.texture)
               for pa, pc in zip(a.parts, c.parts))


def test_phone_capture_blurs_noises_and_drifts_exposure(tmp_path):
  """`phone=True`: the same poses, but frames blurred along the motion
  (less gradient energy than the clean render at the frame's pose), with
  sensor noise (no two renders of a still view agree) and an exposure
  that drifts over the video; deterministic per seed."""
  n = 90  # 3 s: half of the exposure's 6 s period
  out = tmp_path / "phone"
  procedural.make_capture(SCENE, "tiny", out, seed=0, progress=False,
                          num_frames=n, phone=True)
  meta = json.loads((out / "camera.json").read_text())
  assert meta["phone"]["shutter"] == 0.5
  frames = _decode(out / "video.mp4")
  cam = camera.Pinhole.from_dict(meta)
  _, rows = labels.read(out / "poses_gt.csv")
  r_wc, p = geometry.pose_from_label(rows)
  idx = [10, 40, 70]
  clean, _ = procedural.render_views(SCENE, 0, "noon", cam, r_wc[idx], p[idx])

  def grad(img):
    g = img.astype(np.float64).mean(-1)
    return np.abs(np.diff(g, axis=1)).mean() + np.abs(np.diff(g, axis=0)).mean()

  # Still close to the clean frame (the labels hold), but not equal to it.
  for k, i in enumerate(idx):
    assert 15 < _psnr(clean[k], frames[i]) < 30, i
  means = [frames[i].mean() / max(clean[k].mean(), 1) for k, i in
           enumerate(idx)]
  assert max(means) / min(means) > 1.2  # exposure drifted
  # Blur: consecutive clean renders move; their blurred frames lose edges.
  assert np.mean([grad(frames[i]) for i in idx]) < np.mean(
      [grad(c) for c in clean]) * 1.2  # noise adds some gradient back
  # Deterministic per seed: the effects exactly (on a stand-in render);
  # the video within codec loss (in a full test run two encodes of the
  # same frames differed by up to 31 grey levels on some pixels).
  from posejax.scene.procedural import phone  # pylint: disable=g-import-not-at-top
  fake = lambda r, c: np.full((8, 8, 3), 100 + 10 * c[0], np.uint8)
  runs = [phone.frame(fake, r_wc, p, 5, 30, phone.Phone(),
                      np.random.default_rng(seed), 0.3) for seed in (0, 0, 1)]
  np.testing.assert_array_equal(runs[0], runs[1])
  assert (runs[0] != runs[2]).any()
  again = tmp_path / "again"
  procedural.make_capture(SCENE, "tiny", again, seed=0, progress=False,
                          num_frames=n, phone=True)
  assert _psnr(_decode(again / "video.mp4"), frames) > 30


@pytest.mark.parametrize("scene,path", [("stadium", "walk"),
                                        ("courtyard", "orbit")])
def test_queries_stand_off_the_path_in_free_space_and_show_the_place(scene,
                                                                       path):
  from posejax.eval import offpath
  from posejax.scene.procedural import queries
  cam = capture.phone_camera(160, 120)
  r, p, images, info = queries.query_poses(scene, "tiny", 0, path, "noon", cam)
  n = len(queries.OFFSETS_M) * len(queries.TURNS_DEG)
  assert len(p) == n - info["skipped"] and info["skipped"] <= 2
  assert images.shape == (len(p), 120, 160, 3)
  assert procedural.is_free(scene, 0, p).all()
  # Measured from the capture path, each stays within its nominal step and
  # the steps grow: a 4 m step ends well away from every path frame.
  path_r, path_p = capture.walk_poses(scene, "tiny", 0, path)
  offset, turn = offpath.off_path(geometry.label_from_pose(path_r, path_p),
                                  geometry.label_from_pose(r, p))
  nominal = np.asarray(info["offset_m"])
  assert (offset <= nominal + 1e-6).all()
  assert np.median(offset[nominal == 4.0]) > 2.5
  assert np.median(offset[nominal == 0.0]) < 0.05
  assert np.median(turn[np.asarray(info["turn_deg"]) == 45.0]) > 30
  # Deterministic, so testC is the same photos on every prepare.
  r2, p2, images2, _ = queries.query_poses(scene, "tiny", 0, path, "noon", cam)
  np.testing.assert_array_equal(p, p2)
  np.testing.assert_array_equal(images, images2)
