"""prepare: alignment, the scene directory, bad inputs, and whole runs."""

import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from posejax import geometry, imaging, prepare
from posejax.scene import align, fitting, labels, sfm, video
from posejax.scene import scene_dir as sd
from test_video import write_video


def _prepare(*args, cwd=None):
  return subprocess.run([sys.executable, "-m", "posejax.prepare", *args],
                        capture_output=True, text=True, cwd=cwd)


# --- alignment ---------------------------------------------------------------

def _walk(n=40, seed=0):
  """A camera loop 1.6 m above flat ground (z = 0) with sway, plus points."""
  rng = np.random.default_rng(seed)
  t = np.linspace(0, 2 * np.pi, n, endpoint=False)
  p = np.stack([10 * np.cos(t), 6 * np.sin(t), np.full(n, 1.6)], -1)
  yaw = np.rad2deg(t) + 90 + rng.normal(0, 10, n)
  pyr = np.stack([rng.normal(-5, 3, n), yaw, rng.normal(0, 3, n)], -1)
  r_wc = geometry.matrix_from_euler(pyr)
  ground = np.concatenate([rng.uniform(-15, 15, (400, 2)),
                           rng.normal(0, 0.005, (400, 1))], 1)
  walls = np.concatenate([rng.uniform(-15, 15, (300, 1)),
                          np.full((300, 1), 12.0),
                          rng.uniform(0, 8, (300, 1))], 1)
  return r_wc, p, np.concatenate([ground, walls])


def _to_sfm(r_wc, p, pts, seed=1):
  """The same scene in an arbitrary SfM frame: x_sfm = s R x + t."""
  rng = np.random.default_rng(seed)
  s, rot, t = 0.37, geometry.random_rotations(1, rng)[0], rng.normal(size=3)
  r2, p2 = fitting.apply_sim3(s, rot, t, r_wc, p)
  return r2, p2, s * pts @ rot.T + t


def test_gravity_alignment_recovers_up_and_metric_scale():
  # Gravity is a mean of 200 swaying cameras: ~0.2 deg, i.e. a few cm of
  # height across the 20 m loop.
  r_wc, p, pts = _walk(n=200)
  r_s, p_s, pts_s = _to_sfm(r_wc, p, pts)
  a = align.from_gravity(r_s, p_s, pts_s, camera_height=1.6)
  assert a.metric and a.method == "gravity_camera_up+ground"
  r_w, p_w = a.apply(r_s, p_s)
  # Up is recovered: heights above the ground and pitch/roll match the truth
  # (yaw is free, so compare z and the tilt of each camera).
  np.testing.assert_allclose(p_w[:, 2] - a.info["ground_z"], 1.6, atol=0.05)
  tilt_true = np.rad2deg(np.arccos(np.clip(-r_wc[:, 2, 1], -1, 1)))
  tilt_got = np.rad2deg(np.arccos(np.clip(-r_w[:, 2, 1], -1, 1)))
  np.testing.assert_allclose(tilt_got, tilt_true, atol=0.5)
  # Distances are metric again.
  d_true = np.linalg.norm(p[1:] - p[:-1], axis=1)
  d_got = np.linalg.norm(p_w[1:] - p_w[:-1], axis=1)
  np.testing.assert_allclose(d_got, d_true, rtol=0.02)
  np.testing.assert_allclose(p_w.mean(0), 0, atol=1e-9)  # origin: centroid


def test_gravity_alignment_without_scale_says_so():
  r_wc, p, pts = _walk()
  a = align.from_gravity(*_to_sfm(r_wc, p, pts))
  assert not a.metric and a.scale == 1.0
  assert "SfM units" in a.to_dict()["scale_from"]


def test_true_pose_alignment_is_exact_on_exact_data():
  r_wc, p, pts = _walk()
  r_s, p_s, _ = _to_sfm(r_wc, p, pts)
  for a in (align.from_true_centres(p_s, p),
            align.from_true_poses(r_s, p_s, r_wc, p)):
    r_w, p_w = a.apply(r_s, p_s)
    assert geometry.position_error_m(p_w, p).max() < 1e-9
    assert geometry.rotation_error_deg(r_w, r_wc).max() < 1e-6


def test_true_pose_alignment_holds_rotation_on_a_straight_path():
  """A short, nearly straight walk with centimetre noise: the rotation about
  the path is what centres alone cannot pin down; orientations can."""
  rng = np.random.default_rng(3)
  n = 22
  p = np.stack([np.linspace(0, 5, n), rng.normal(0, 0.02, n),
                1.6 + rng.normal(0, 0.02, n)], -1)
  r_wc = geometry.matrix_from_euler(rng.normal(0, 3, (n, 3)))
  r_s, p_s, _ = _to_sfm(r_wc, p, np.zeros((1, 3)))
  noisy = p_s + rng.normal(0, 0.004, p_s.shape)
  a = align.from_true_poses(r_s, noisy, r_wc, p)
  r_w, _ = a.apply(r_s, noisy)
  assert geometry.rotation_error_deg(r_w, r_wc).max() < 1e-6
  assert abs(a.scale - 1 / 0.37) < 0.01



def _orbit(n=60, seed=0, arc_deg=360.0):
  """Cameras circling an object 7 m away, looking down 30-60 deg, with hand
  roll, over flat ground (z = 0) plus points on the object and a wall."""
  rng = np.random.default_rng(seed)
  phi = np.deg2rad(np.linspace(0, arc_deg, n, endpoint=False))
  p = np.stack([7 * np.cos(phi), 7 * np.sin(phi),
                rng.uniform(3, 5, n)], -1)
  yaw = np.rad2deg(np.arctan2(np.cos(phi), -np.sin(phi)))  # at the centre
  pyr = np.stack([rng.uniform(-60, -30, n), yaw, rng.normal(0, 1.5, n)], -1)
  ground = np.concatenate([rng.uniform(-12, 12, (600, 2)),
                           rng.normal(0, 0.005, (600, 1))], 1)
  column = np.concatenate([rng.normal(0, 0.3, (300, 2)),
                           rng.uniform(0, 3, (300, 1))], 1)
  return geometry.matrix_from_euler(pyr), p, np.concatenate([ground, column])


def test_gravity_from_cameras_holds_where_the_mean_image_up_fails():
  """Half an orbit looking down 30-60 deg: the mean image-up leans ~25 deg
  toward the object; the level image-right axes give up to a fraction of
  a degree (the hand's 1.5 deg roll averages out)."""
  r_wc, _, _ = _orbit(n=40, arc_deg=180.0)
  mean_up = (-r_wc[:, :, 1]).mean(0)
  assert fitting.angle_between_deg(mean_up, [0, 0, 1]) > 15.0
  up, info = fitting.gravity_from_cameras(r_wc)
  assert info["method"] == "level_image_right"
  assert fitting.angle_between_deg(up, [0, 0, 1]) < 0.7
  # A walk in one direction: the right axes are parallel, and the mean
  # image-up is used within the plane they leave free (as good as the
  # pitches average out: here +-5 deg, so exactly).
  r_line = geometry.matrix_from_euler(np.stack(
      [np.tile([-5.0, 5.0], 5), np.full(10, 30.0), np.zeros(10)], -1))
  up, info = fitting.gravity_from_cameras(r_line)
  assert info["method"] == "mean_image_up_in_plane"
  assert fitting.angle_between_deg(up, [0, 0, 1]) < 1e-6


def test_rotation_between_is_the_smallest_turn():
  rng = np.random.default_rng(0)
  for a, b in [*rng.normal(size=(5, 2, 3)), ([0, 0, 1], [0, 0, -1]),
               ([1, 0, 0], [1, 0, 0])]:
    rot = fitting.rotation_between(a, b)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(rot) - 1) < 1e-9
    assert fitting.angle_between_deg(rot @ np.asarray(a), b) < 1e-6
    # Its angle is the angle between the two vectors (nothing more).
    turn = np.rad2deg(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1, 1)))
    assert abs(turn - fitting.angle_between_deg(a, b)) < 1e-5


def test_freely_rolling_cameras_take_up_from_the_floor():
  """Half an orbit looking down 30-60 deg at a floor, the phone rolled by
  up to +-65 deg: the image-right axes no longer share a plane and their
  'up' is tens of degrees off, so the floor under the cameras decides; a
  wall beside them, with more points than the floor, does not."""
  rng = np.random.default_rng(3)
  n = 40
  phi = np.deg2rad(np.linspace(0, 180, n, endpoint=False))
  p = np.stack([3 * np.cos(phi), 3 * np.sin(phi), rng.uniform(1, 1.6, n)], -1)
  yaw = np.rad2deg(np.arctan2(np.cos(phi), -np.sin(phi)))
  pyr = np.stack([rng.uniform(-70, -40, n), yaw, rng.uniform(-65, 65, n)], -1)
  r_wc = geometry.matrix_from_euler(pyr)
  floor = np.concatenate([rng.uniform(-4, 4, (800, 2)),
                          rng.normal(0, 0.003, (800, 1))], 1)
  wall = np.stack([rng.uniform(-4, 4, 1000), np.full(1000, -4.0)
                   + rng.normal(0, 0.003, 1000), rng.uniform(0, 3, 1000)], -1)
  pts = np.concatenate([floor, wall])
  cam_up, info = fitting.gravity_from_cameras(r_wc)
  sv = info["singular_values"]
  assert sv[2] > align.ROLLING_RATIO * sv[0]
  assert fitting.angle_between_deg(cam_up, [0, 0, 1]) > 5.0
  r_s, p_s, pts_s = _to_sfm(r_wc, p, pts)
  up, info = align.estimate_up(r_s, p_s, pts_s)
  assert info["source"] == "ground_plane_rolling_cameras"
  # _to_sfm's rotation (its rng's first draw) takes world up to SfM's.
  rot = geometry.random_rotations(1, np.random.default_rng(1))[0]
  assert fitting.angle_between_deg(rot.T @ up, [0, 0, 1]) < 1.0
  # A level hand-held capture keeps the cameras' (and ground's) answer.
  r_l, p_l, pts_l = _orbit()
  assert align.estimate_up(r_l, p_l, pts_l)[1]["source"] == "ground_plane"


def test_level_turns_an_imported_frame_to_gravity_up():
  """The orbit's poses imported in a frame turned 90 deg about x (y up, as
  NeRF tools write it): `level` finds the ground plane below the cameras,
  checks it against their up, and rotates the frame back to z-up; a frame
  that is already level is kept."""
  r_wc, p, pts = _orbit()
  turn = geometry.matrix_from_euler(np.array([90.0, 0.0, 0.0])) @ \
      geometry.R0.T  # a pure 90 deg turn about x
  np.testing.assert_allclose(turn @ [0, 0, 1], [0, -1, 0], atol=1e-12)
  r_imp, p_imp = fitting.apply_sim3(1.0, turn, np.zeros(3), r_wc, p)
  pts_imp = pts @ turn.T
  r_s, p_s, pts_s = _to_sfm(r_imp, p_imp, pts_imp)
  imported = align.from_true_poses(r_s, p_s, r_imp, p_imp)
  got = align.level(imported, r_s, p_s, pts_s)
  lv = got.info["level"]
  assert lv["applied"] and abs(lv["imported_tilt_deg"] - 90.0) < 0.5
  assert lv["source"] == "ground_plane"
  r_w, p_w = got.apply(r_s, p_s)
  # z-up again: heights and tilts match the truth; only yaw may differ.
  np.testing.assert_allclose(p_w[:, 2], p[:, 2], atol=0.02)
  np.testing.assert_allclose(geometry.euler_from_matrix(r_w)[:, 0],
                             geometry.euler_from_matrix(r_wc)[:, 0], atol=0.2)
  ground = align.ground_plane(got.points(pts_s), [0, 0, 1], p_w)
  assert fitting.angle_between_deg(ground["normal"], [0, 0, 1]) < 0.2
  # R_scene_from_imported takes the imported frame to the scene's.
  rot = np.asarray(lv["R_scene_from_imported"])
  np.testing.assert_allclose(p_imp @ rot.T, p_w, atol=1e-6)
  # Already level: kept as is.
  same = align.level(align.from_true_poses(r_s, p_s, r_wc, p), r_s, p_s, pts_s)
  assert not same.info["level"]["applied"]
  np.testing.assert_allclose(same.R, align.from_true_poses(
      r_s, p_s, r_wc, p).R)


# --- matching pairs, scene dir pieces ----------------------------------------

def test_video_pairs_have_overlap_and_loop_closure():
  names = [f"f{i:03d}" for i in range(100)]
  split = video.split_names(names, 9)
  opts = sfm.Options(overlap=5, loop_every=10, exhaustive_max=0)
  pairs, method = sfm.pairs_for(split["train"], split["testA"], names, opts)
  assert method == "sequential"
  pairs = {frozenset(p) for p in pairs}
  train = split["train"]
  assert all({train[i], train[i + 1]} in pairs for i in range(len(train) - 1))
  assert {train[0], train[80]} in pairs  # keyframes: loop closure
  for t in split["testA"]:
    partners = {b for p in pairs if t in p for b in p if b != t}
    k = names.index(t)
    assert {names[k - 1], names[k + 1]} & set(train) <= partners


def test_staging_leaves_nothing_on_failure(tmp_path):
  out = tmp_path / "scene"
  with pytest.raises(RuntimeError):
    with sd.staging(out) as tmp:
      (tmp / "scene.json").write_text("{}")
      raise RuntimeError("boom")
  assert not out.exists() and not list(tmp_path.iterdir())


# --- bad inputs through the CLI ----------------------------------------------

def _fails_cleanly(capsys, out, pattern, *args):
  """prepare.main exits non-zero with `error: ...pattern...` and no scene."""
  with pytest.raises(SystemExit) as e:
    prepare.main([*args, "--out", str(out)])
  err = capsys.readouterr().err
  assert e.value.code != 0
  assert "error: " in err and pattern in err, err
  assert not out.exists()
  assert not list(out.parent.glob(out.name + ".partial-*"))


def _sfm_in_child(statements: str) -> list[str]:
  """What `statements` print, run with pycolmap and posejax.scene.sfm in a
  child: pycolmap stays out of this process (docs/decisions.md)."""
  code = "import pycolmap; from posejax.scene import sfm; " + statements
  return subprocess.run([sys.executable, "-c", code], capture_output=True,
                        text=True, check=True).stdout.split()


def test_ba_global_ratio_reaches_pycolmaps_mapper():
  """--ba_global_ratio sets both of pycolmap's growth ratios."""
  out = _sfm_in_child(
      "o = sfm.mapping_options(pycolmap, ['a', 'b'], "
      "sfm.Options(ba_global_ratio=1.5, fix_intrinsics=True)); "
      "print(o.ba_global_frames_ratio, o.ba_global_points_ratio, "
      "o.ba_refine_focal_length, o.image_names)")
  assert out[:3] == ["1.5", "1.5", "False"] and "'a.jpg'," in out[3]
  assert prepare.parse_args(["--scene", "stadium", "--out", "x"]
                            ).ba_global_ratio == 1.1  # pycolmap's own


def test_global_mapper_options_keep_given_intrinsics():
  """With exact intrinsics, GLOMAP's bundle adjustment must not refine them,
  as the incremental mapper does not."""
  out = _sfm_in_child(
      "o = sfm.global_mapping_options(pycolmap, ['a', 'b'], "
      "sfm.Options(mapper='global', fix_intrinsics=True, seed=3)); "
      "ba = o.mapper.bundle_adjustment; "
      "print(ba.refine_focal_length, ba.refine_principal_point, "
      "ba.refine_extra_params, o.random_seed, o.image_names)")
  assert out[:4] == ["False", "False", "False", "3"] and "'a.jpg'," in out[4]


def test_auto_maps_long_captures_globally():
  assert sfm.choose_mapper(22) == "incremental"
  assert sfm.choose_mapper(sfm.GLOBAL_FROM - 1) == "incremental"
  assert sfm.choose_mapper(sfm.GLOBAL_FROM) == "global"
  assert sfm.choose_mapper(5000, "incremental") == "incremental"
  assert sfm.choose_mapper(5, "global") == "global"
  with pytest.raises(ValueError, match="'hierarchical'"):
    sfm.choose_mapper(5, "hierarchical")
  assert prepare.parse_args(["--scene", "stadium", "--out", "x"]
                            ).mapper == "auto"


def test_cli_unknown_mapper(tmp_path, capsys):
  _fails_cleanly(capsys, tmp_path / "s", "--mapper: invalid choice",
                 "--scene", "stadium", "--mapper", "hierarchical")


def test_cli_ba_global_ratio_must_exceed_one(tmp_path, capsys):
  _fails_cleanly(capsys, tmp_path / "s", "--ba_global_ratio 1: must be above 1",
                 "--scene", "stadium", "--ba_global_ratio", "1")


def test_cli_missing_file(tmp_path, capsys):
  _fails_cleanly(capsys, tmp_path / "s", "none.mp4: no such file",
                 "--video", str(tmp_path / "none.mp4"))


def test_cli_not_a_video(tmp_path, capsys):
  bad = tmp_path / "clip.mp4"
  bad.write_bytes(b"\x00garbage" * 100)
  _fails_cleanly(capsys, tmp_path / "s", "clip.mp4: not a readable video",
                 "--video", str(bad))


def test_cli_zero_frames(tmp_path, capsys):
  write_video(tmp_path / "empty.mp4", 0)
  _fails_cleanly(capsys, tmp_path / "s",
                 "empty.mp4: has no video stream (zero frames)",
                 "--video", str(tmp_path / "empty.mp4"))


def test_cli_bad_pose_file(tmp_path, capsys):
  write_video(tmp_path / "v.mp4", 40)
  (tmp_path / "t.json").write_text("[]")
  _fails_cleanly(capsys, tmp_path / "s", "t.json: no \"frames\" list",
                 "--video", str(tmp_path / "v.mp4"), "--transforms",
                 str(tmp_path / "t.json"))


def test_cli_identical_frames_fail_in_sfm(tmp_path, capsys):
  rng = np.random.default_rng(0)
  img = rng.integers(0, 256, (48, 64, 3), np.uint8)
  img = np.kron(img, np.ones((4, 4, 1), np.uint8))  # SIFT-friendly blobs
  frames = tmp_path / "same"
  frames.mkdir()
  from PIL import Image  # pylint: disable=g-import-not-at-top
  for i in range(12):
    Image.fromarray(img).save(frames / f"{i:03d}.png")
  # The count is in the message, not the f-string's source (issue 17.5),
  # and it says what to record differently.
  _fails_cleanly(capsys, tmp_path / "s", "SfM found no initial pair among "
                 "11 train frames (too few matches: identical, textureless or "
                 "unrelated frames?); record the place moving slowly",
                 "--images", str(frames), "--preset", "tiny")


def test_cli_too_short_a_video_says_what_to_record(tmp_path, capsys):
  write_video(tmp_path / "short.mp4", 60)  # 2 s: 6 frames at 3 Hz
  _fails_cleanly(capsys, tmp_path / "s", "only 6 frames at --fps 3.0; "
                 "posejax needs at least 10 (record a longer video",
                 "--video", str(tmp_path / "short.mp4"))


def test_cli_refuses_to_overwrite(tmp_path, capsys):
  out = tmp_path / "s"
  out.mkdir()
  (out / "keep.txt").write_text("mine")
  write_video(tmp_path / "v.mp4", 40)
  with pytest.raises(SystemExit):
    prepare.main(["--video", str(tmp_path / "v.mp4"), "--out", str(out)])
  assert "--overwrite" in capsys.readouterr().err
  assert (out / "keep.txt").read_text() == "mine"



def test_staging_sweeps_dead_runs_and_keeps_the_old_scene_whole(tmp_path):
  """Issue 17.3: a killed run's `<out>.partial-<pid>` is removed by the
  next run (a live one's is kept); --overwrite moves the old scene aside
  only once the new one is complete, and a failed run keeps it."""
  dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                            capture_output=True, text=True, check=True).stdout)
  out = tmp_path / "s"
  (tmp_path / f"s.partial-{dead}").mkdir()
  (tmp_path / f"s.partial-{dead}-old").mkdir()
  live = tmp_path / f"s.partial-{os.getppid()}"
  live.mkdir()
  out.mkdir()
  (out / "scene.json").write_text("old")
  with pytest.raises(RuntimeError):
    with sd.staging(out, overwrite=True) as tmp:
      (tmp / "scene.json").write_text("half")
      raise RuntimeError("killed")
  assert (out / "scene.json").read_text() == "old"
  with sd.staging(out, overwrite=True) as tmp:
    (tmp / "scene.json").write_text("new")
  assert (out / "scene.json").read_text() == "new"
  assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["s", live.name])


def _children(pid: int) -> list[int]:
  """Every descendant of pid (Linux /proc)."""
  out, todo = [], [pid]
  while todo:
    p = todo.pop()
    for task in pathlib.Path(f"/proc/{p}/task").glob("*"):
      kids = (task / "children").read_text().split()
      out += [int(k) for k in kids]
      todo += [int(k) for k in kids]
  return out


@pytest.mark.slow
def test_sigkill_during_sfm_leaves_no_orphan_and_a_clean_rerun(tmp_path):
  """Issue 17.3: prepare killed while SfM runs in its child: the child dies
  too, and the rerun succeeds with no stale folder beside the scene."""
  pytest.importorskip("posejax.scene.procedural")
  out = tmp_path / "stadium"
  args = [sys.executable, "-m", "posejax.prepare", "--scene", "stadium",
          "--preset", "tiny", "--out", str(out)]
  proc = subprocess.Popen(args, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  db = tmp_path / f"stadium.partial-{proc.pid}" / "sfm" / "database.db"
  deadline = time.time() + 300
  while not db.exists() and proc.poll() is None and time.time() < deadline:
    time.sleep(0.1)
  assert proc.poll() is None, "prepare ended before SfM started"
  time.sleep(1.0)  # well inside SIFT / matching
  children = _children(proc.pid)
  assert children, "SfM runs in a child process"
  proc.kill()
  proc.wait()
  deadline = time.time() + 10
  while any(pathlib.Path(f"/proc/{c}").exists() for c in children) and \
      time.time() < deadline:
    time.sleep(0.1)
  alive = [c for c in children if pathlib.Path(f"/proc/{c}/status").exists()
           and "zombie" not in pathlib.Path(f"/proc/{c}/status").read_text()]
  assert not alive, f"orphaned SfM processes {alive}"
  res = _prepare("--scene", "stadium", "--preset", "tiny", "--out", str(out))
  assert res.returncode == 0, res.stderr[-3000:]
  _check_scene(out)
  assert [p.name for p in tmp_path.iterdir()] == ["stadium"]

# --- whole runs --------------------------------------------------------------

def _check_scene(out, min_registered=0.95):
  scene = sd.SceneDir(out)
  meta = scene.meta
  # No path into the staging folder, which is gone once renamed.
  assert ".partial-" not in scene.meta_path.read_text()
  # Every frame's checksum is recorded, and holds.
  from posejax import atomic  # pylint: disable=g-import-not-at-top
  sums = atomic.checked(json.loads((out / sd.FRAME_SUMS).read_text()), out)
  assert sorted(sums) == sorted(p.name for p in (out / "frames").glob("*.jpg"))
  for name in list(sums)[:5]:
    scene.check_frame(out / "frames" / name)
  c = meta["counts"]
  assert c["train_registered"] >= min_registered * c["train"]
  split = scene.split
  assert not set(split["train"]) & set(split["testA"])
  for s in ("train", "testA"):
    names, rows = scene.labels(s)
    assert set(names) <= set(split[s])
    shard = scene.shards(s, verify=True)
    assert shard.all_names() == names
    np.testing.assert_allclose(shard.all_poses(), rows, rtol=1e-6, atol=1e-5)
    assert shard.image_shape == (meta["shard_size"], meta["shard_size"], 3)
  dropped = set(meta["testA_dropped"])
  assert set(scene.labels("testA")[0]) | dropped == set(split["testA"])
  assert scene.shard_camera == imaging.square_camera(scene.pinhole,
                                                     meta["shard_size"])
  xyz, _ = scene.points()
  assert len(xyz) == c["points"] > 100
  for key in ("name", "source", "preset", "camera", "pinhole", "shard_size",
              "shard_camera", "alignment", "bounds", "counts", "testA_dropped",
              "timings_s", "versions"):
    assert key in meta
  return scene


@pytest.mark.parametrize("mapper", [
    "incremental", pytest.param("global", marks=pytest.mark.slow)])
def test_tiny_stadium(tmp_path, mapper):
  pytest.importorskip("posejax.scene.procedural",
                      reason="procedural places not built yet")
  out = tmp_path / "stadium"
  res = _prepare("--scene", "stadium", "--preset", "tiny", "--mapper", mapper,
                 "--out", str(out))
  assert res.returncode == 0, res.stderr[-3000:]
  scene = _check_scene(out)
  meta = scene.meta
  assert meta["sfm"]["options"]["mapper"] == meta["mapper"] == mapper
  assert scene.meta["alignment"]["metric"]
  acc = scene.meta["label_accuracy"]["testA"]
  assert acc["median_position"] < 0.05 and acc["median_rotation_deg"] < 0.5
  # The *_gt labels are the capture's true poses for the same frames.
  gt_names, gt = scene.labels("testA_gt")
  true_names, true = labels.read(out / "capture" / "poses_gt.csv")
  idx = [true_names.index(n) for n in gt_names]
  np.testing.assert_allclose(gt, true[idx], atol=1e-6)
  # testC: renders of the true place off the path, labelled with their true
  # poses, in the shards beside testA and in split.json.
  c_names, c_rows = scene.labels("testC")
  assert scene.split["testC"] == c_names and len(c_names) == meta["counts"][
      "testC"] == 25
  assert scene.shards("testC").all_names() == c_names
  assert all((out / "frames" / f"{n}.jpg").exists() for n in c_names)
  _, c_gt = scene.labels("testC_gt")
  np.testing.assert_array_equal(c_rows, c_gt)



def _orbit_imported_turned_90_about_x(tmp_path, path: str):
  """The courtyard's tiny `path` capture, its true poses written as a
  transforms.json in a frame turned 90 deg about x (y up), prepared from
  them -> (scene, true label rows, degrees between the scene's up and the
  true one)."""
  procedural = pytest.importorskip("posejax.scene.procedural")
  from posejax.scene import formats  # pylint: disable=g-import-not-at-top
  cap = tmp_path / "capture"
  procedural.make_capture("courtyard", "tiny", cap, path=path,
                          progress=False)
  names, rows = labels.read(cap / "poses_gt.csv")
  r_wc, p = geometry.pose_from_label(rows)
  turn = fitting.rotation_between([0, 0, 1], [0, -1, 0])  # 90 about x
  r_imp, p_imp = fitting.apply_sim3(1.0, turn, np.zeros(3), r_wc, p)
  cam = json.loads((cap / "camera.json").read_text())
  formats.write_transforms(tmp_path / "transforms.json", formats.Poses(
      names, r_imp, p_imp, {"model": "PINHOLE", "width": cam["width"],
                            "height": cam["height"], "params": [
                                cam["fx"], cam["fy"], cam["cx"], cam["cy"]]}))
  out = tmp_path / "scene"
  res = _prepare("--video", str(cap / "video.mp4"), "--poses",
                 str(tmp_path / "transforms.json"), "--preset", "tiny",
                 "--fps", "6", "--out", str(out))  # 7.5 deg of orbit apart
  assert res.returncode == 0, res.stderr[-3000:]
  scene = _check_scene(out)
  # The scene's frame against the true z-up one: a turn about z only.
  l_names, l_rows = scene.labels("train")
  r_got, _ = geometry.pose_from_label(l_rows)
  r_true = r_wc[[names.index(n) for n in l_names]]
  u, _, vt = np.linalg.svd((r_got @ np.swapaxes(r_true, -1, -2)).sum(0))
  frame = u @ vt
  return scene, rows, fitting.angle_between_deg(frame @ [0, 0, 1], [0, 0, 1])


@pytest.mark.slow
def test_orbit_imported_turned_90_about_x_comes_out_z_up(tmp_path):
  """A procedural capture circling the courtyard's fountain, looking down
  30-60 deg, imported as a transforms.json whose frame is turned 90 deg
  about x (y up): the scene comes out z-up, its ground within 2 deg of
  level, and the true poses follow the scene's frame."""
  scene, rows, tilt = _orbit_imported_turned_90_about_x(tmp_path, "orbit")
  lv = scene.meta["alignment"]["level"]
  assert lv["applied"] and abs(lv["imported_tilt_deg"] - 90.0) < 2.0, lv
  # The scene's frame against the true z-up one: a turn about z only.
  assert tilt < 2.0
  l_rows = scene.labels("train")[1]
  xyz, _ = sd.SceneDir(scene.path).points()
  ground = align.ground_plane(xyz, [0, 0, 1], geometry.pose_from_label(
      l_rows)[1])
  assert fitting.angle_between_deg(ground["normal"], [0, 0, 1]) < 2.0
  # The *_gt labels are the true poses turned into the scene's frame too.
  acc = scene.meta["label_accuracy"]["testA"]
  assert acc["median_rotation_deg"] < 1.0, acc


@pytest.mark.slow
def test_freely_rolled_orbit_imported_turned_90_about_x_comes_out_z_up(
    tmp_path):
  """The orbit rolled freely by +-60 deg (a phone turned in the hand while
  looking down), imported turned 90 deg about x: still z-up within 2 deg."""
  scene, rows, tilt = _orbit_imported_turned_90_about_x(tmp_path,
                                                        "orbit_rolling")
  assert np.ptp(rows[:, 9]) > 90.0  # the rolls span most of +-60 deg
  assert tilt < 2.0, scene.meta["alignment"]["level"]


@pytest.mark.slow
def test_fox_with_transforms(tmp_path, shared_data):
  out = tmp_path / "fox"
  res = _prepare("--images", str(shared_data / "fox/images"), "--transforms",
                 str(shared_data / "fox/transforms.json"), "--out", str(out),
                 "--max_size", "960", "--matching", "sequential",
                 "--preset", "tiny")
  assert res.returncode == 0, res.stderr[-3000:]
  assert "17 of 67 listed frames have no image" in res.stderr
  scene = _check_scene(out)
  acc = scene.meta["label_accuracy"]
  assert acc["train"]["median_position_over_extent"] < 0.01
  assert acc["testA"]["median_position_over_extent"] < 0.01
  assert acc["testA"]["median_rotation_deg"] < 1.0
  assert scene.meta["undistorted"]  # OPENCV camera: shards are undistorted
  assert json.loads((out / "split.json").read_text())["testA"]


_UNDISTORT = """
import json, sys, pycolmap
from posejax.scene import sfm
cam = pycolmap.Camera.create_from_model_name(1, "OPENCV", 0.0, 64, 48)
cam.params = [60.0, 58.0, 31.0, 25.0, -0.2, 0.05, 0.003, -0.002]
pin, umap = sfm._undistortion(pycolmap, cam)
print(json.dumps({"pinhole": pin, "map": umap.tolist()}))
"""


def test_undistortion_map_follows_the_opencv_model():
  """Each undistorted pixel samples where the OPENCV model maps its ray
  (pycolmap in its own process, as in prepare)."""
  res = subprocess.run([sys.executable, "-c", _UNDISTORT], capture_output=True,
                       text=True, check=True)
  got = json.loads(res.stdout.strip().splitlines()[-1])
  pin, umap = got["pinhole"], np.array(got["map"])
  assert umap.shape == (pin["height"], pin["width"], 2)
  u, v = np.meshgrid(np.arange(pin["width"]) + 0.5,
                     np.arange(pin["height"]) + 0.5)
  x, y = (u - pin["cx"]) / pin["fx"], (v - pin["cy"]) / pin["fy"]
  k1, k2, p1, p2 = -0.2, 0.05, 0.003, -0.002
  r2 = x * x + y * y
  radial = 1 + k1 * r2 + k2 * r2 * r2
  xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
  yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
  np.testing.assert_allclose(umap[..., 0], 60.0 * xd + 31.0, atol=1e-3)
  np.testing.assert_allclose(umap[..., 1], 58.0 * yd + 25.0, atol=1e-3)
  # Resampling with an identity map returns the frame unchanged.
  img = np.random.default_rng(0).integers(0, 256, (8, 10, 3), np.uint8)
  ident = np.stack(np.meshgrid(np.arange(10) + 0.5, np.arange(8) + 0.5), -1)
  np.testing.assert_array_equal(imaging.undistort(img, ident.astype(np.float32)),
                                img)


def test_cli_unknown_scene(tmp_path, capsys):
  pytest.importorskip("posejax.scene.procedural")
  _fails_cleanly(capsys, tmp_path / "s", "--scene moon: unknown scene",
                 "--scene", "moon", "--preset", "tiny")


def test_ground_plane_of_a_dense_cloud():
  """200k points (a demo scene has ~80k): the plane fit works in 3x3 (an
  SVD of the points asked for 47.6 GiB on the orbit's 79,890)."""
  rng = np.random.default_rng(0)
  pts = np.concatenate([rng.uniform(-5, 5, (200_000, 2)),
                        rng.normal(0, 0.01, (200_000, 1))], 1)
  plane = align.ground_plane(pts, [0.0, 0.05, 1.0], np.array([[0, 0, 1.5]]))
  assert fitting.angle_between_deg(plane["normal"], [0, 0, 1]) < 0.05
  assert plane["fraction"] > 0.9


@pytest.mark.slow
@pytest.mark.parametrize("with_poses", [False, True])
def test_an_unordered_folder_is_matched_in_linear_pairs(tmp_path, with_poses):
  """40 stadium frames under hashed names (no sequence to follow): auto
  matches them by retrieval on their own SIFT, or by their poses when a
  transforms.json comes along; either way a fraction of all pairs, with
  every train frame registered and testA labels within 5 cm / 0.5 deg."""
  import hashlib  # pylint: disable=g-import-not-at-top
  import shutil  # pylint: disable=g-import-not-at-top
  procedural = pytest.importorskip("posejax.scene.procedural")
  from posejax.scene import formats  # pylint: disable=g-import-not-at-top
  cap = tmp_path / "capture"
  procedural.make_capture("stadium", "tiny", cap, progress=False)
  frames = video.extract_video(cap / "video.mp4", tmp_path / "frames", 5.0)
  folder = tmp_path / "photos"
  folder.mkdir()
  hashed = {n: hashlib.sha1(n.encode()).hexdigest()[:8] for n in frames.names}
  for n, h in hashed.items():
    shutil.copy(tmp_path / "frames" / f"{n}.jpg", folder / f"{h}.jpg")
  args = ["--images", str(folder), "--preset", "tiny"]
  if with_poses:
    names, rows = labels.read(cap / "poses_gt.csv")
    r_wc, p = geometry.pose_from_label(rows)
    keep = [i for i, n in enumerate(names) if n in hashed]
    formats.write_transforms(tmp_path / "transforms.json", formats.Poses(
        [hashed[names[i]] for i in keep], r_wc[keep], p[keep]))
    args += ["--poses", str(tmp_path / "transforms.json")]
  out = tmp_path / "scene"
  res = _prepare(*args, "--out", str(out))
  assert res.returncode == 0, res.stderr[-3000:]
  scene = _check_scene(out, min_registered=1.0)
  meta = scene.meta
  assert meta["pairing"] == ("poses" if with_poses else "retrieval")
  c = meta["counts"]
  n_all = c["train"] * (c["train"] - 1) // 2 + c["train"] * c["testA"]
  assert c["matched_pairs"] < 0.6 * n_all, (c, n_all)
  if with_poses:
    acc = meta["label_accuracy"]["testA"]
    assert acc["median_position"] < 0.05 and acc["median_rotation_deg"] < 0.5


@pytest.mark.slow
def test_a_second_capture_registers_as_testC(tmp_path):
  """A real capture's testC: the built-in place's off-path photos given as
  a folder beside its video, registered into the video's model. Compared
  with their true poses through the train frames' own Sim(3)."""
  pytest.importorskip("posejax.scene.procedural",
                      reason="procedural places not built yet")
  made = tmp_path / "made"
  assert _prepare("--scene", "stadium", "--preset", "tiny", "--out",
                  str(made)).returncode == 0
  photos = tmp_path / "photos"
  photos.mkdir()
  true_c = dict(zip(*labels.read(made / "labels" / "testC.csv")))
  for name in true_c:
    (photos / f"{name}.jpg").write_bytes(
        (made / "frames" / f"{name}.jpg").read_bytes())
  out = tmp_path / "video"
  res = _prepare("--video", str(made / "capture" / "video.mp4"),
                 "--query_images", str(photos), "--camera_height", "1.5",
                 "--preset", "tiny", "--out", str(out))
  assert res.returncode == 0, res.stderr[-3000:]
  assert "testC photos" in res.stdout
  scene = _check_scene(out)
  names, rows = scene.labels("testC")
  assert len(names) >= 0.8 * len(true_c) and scene.split["testC"] == names
  assert scene.shards("testC").all_names() == names
  assert not scene.has_labels("testC_gt")  # no true poses came with it
  # Registered testC in the true frame, by the train frames' alignment.
  t_names, t_rows = scene.labels("train")
  true_names, true = labels.read(made / "capture" / "poses_gt.csv")
  _, p_true = geometry.pose_from_label(true[[true_names.index(n)
                                             for n in t_names]])
  s, rot, t = fitting.umeyama_sim3(geometry.pose_from_label(t_rows)[1],
                                   p_true)
  r_c, p_c = fitting.apply_sim3(s, rot, t, *geometry.pose_from_label(rows))
  r_g, p_g = geometry.pose_from_label(np.array(
      [true_c[n[len("query_"):]] for n in names]))
  assert np.median(np.linalg.norm(p_c - p_g, axis=1)) < 0.15
  assert np.median(geometry.rotation_error_deg(r_c, r_g)) < 2.0
  # Another camera's aspect ratio is refused, naming the folder.
  wide = tmp_path / "wide"
  wide.mkdir()
  Image.new("RGB", (400, 100)).save(wide / "x.jpg")
  res = _prepare("--video", str(made / "capture" / "video.mp4"),
                 "--query_images", str(wide), "--preset", "tiny",
                 "--out", str(tmp_path / "bad"))
  assert res.returncode == 2 and "same camera" in res.stderr
  assert str(wide) in res.stderr and not (tmp_path / "bad").exists()
