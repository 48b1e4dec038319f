"""Sampler: grid over the walked footprint, rotation sphere, testB disjoint."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from posejax import geometry
from posejax.synth import sampler


def walk_labels(n=40):
  """A camera walking a 20 m line along x at 1.6 m, looking along +y."""
  p = np.stack([np.linspace(0, 20, n), np.zeros(n), np.full(n, 1.6)], -1)
  pyr = np.stack([np.zeros(n), np.zeros(n), np.zeros(n)], -1)
  return geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)


CFG = sampler.SamplerConfig(num_photos=3600, yaw_step_deg=30.0,
                            pitches_deg=(-10.0, 0.0, 10.0), margin_m=2.0)


def test_nodes_cover_the_dilated_footprint_at_camera_height():
  out = sampler.sample(walk_labels(), CFG, seed=0)
  nodes = out["train"].nodes
  assert len(out["train"].names) == 3600
  # Every node within the margin of the walked line, at the walk's height.
  assert np.all(nodes[:, 0] >= -2.0 - 1e-9) and np.all(nodes[:, 0] <= 22.0)
  assert np.all(np.abs(nodes[:, 1]) <= 2.0 + 1e-9)
  np.testing.assert_allclose(nodes[:, 2], 1.6)
  # And the grid reaches out to the margin (not just the path itself).
  assert np.abs(nodes[:, 1]).max() > 1.0


def test_rotation_sphere_turns_full_circle_at_each_node():
  out = sampler.sample(walk_labels(), CFG, seed=0)["train"]
  r_wc, p = geometry.pose_from_label(out.labels)
  pyr = geometry.euler_from_matrix(r_wc)
  node = np.unique(p, axis=0, return_inverse=True)[1]
  counts = np.bincount(node)
  assert counts.min() >= 30  # 12 yaws x 3 pitches = 36 per node, cycled
  busiest = node == np.argmax(counts)
  yaws = np.unique(np.round(pyr[busiest, 1]).astype(int) % 360)
  assert set(yaws) == set(range(0, 360, 30))
  assert set(np.round(pyr[busiest, 0]).astype(int)) == {-10, 0, 10}
  # Label rows are consistent: quaternion and Euler describe one rotation.
  r_e = geometry.matrix_from_euler(out.labels[:, 7:10])
  assert geometry.rotation_error_deg(r_e, r_wc).max() < 1e-6


def test_deterministic_per_seed():
  cfg = dataclasses.replace(CFG, random=True, orientations=20)
  a = sampler.sample(walk_labels(), cfg, seed=3)
  b = sampler.sample(walk_labels(), cfg, seed=3)
  c = sampler.sample(walk_labels(), cfg, seed=4)
  for split in ("train", "testB"):
    np.testing.assert_array_equal(a[split].labels, b[split].labels)
    assert a[split].names == b[split].names
  assert not np.allclose(a["train"].labels, c["train"].labels)


def test_random_mode_stays_in_the_pitch_and_roll_ranges():
  cfg = dataclasses.replace(CFG, random=True, pitch_range_deg=12.0,
                            roll_range_deg=4.0)
  pyr = sampler.sample(walk_labels(), cfg, seed=0)["train"].labels[:, 7:10]
  assert np.abs(pyr[:, 0]).max() <= 12.0 + 1e-6
  assert np.abs(pyr[:, 2]).max() <= 4.0 + 1e-6
  assert pyr[:, 1].min() < -150 and pyr[:, 1].max() > 150


def test_testb_poses_are_disjoint_from_the_train_grid():
  out = sampler.sample(walk_labels(), CFG, seed=0)
  train, test = out["train"], out["testB"]
  assert len(test.names) == round(3600 * CFG.testb_fraction)
  d, _ = cKDTree(train.nodes).query(test.labels[:, :3])
  assert d.min() > 0.4 * train.spacing  # half a step off in x and y
  yaw = test.labels[:, 8]
  off = np.abs(((yaw + 15.0) % 30.0) - 15.0)  # distance to a train yaw step
  assert off.min() >= 30.0 / 4 - 1e-6
  assert not set(train.names) & set(test.names)


def test_nodes_inside_or_behind_a_wall_are_rejected():
  # A wall of surface points 1 m beside the walk, parallel to it.
  xs, zs = np.meshgrid(np.linspace(-3, 23, 130), np.linspace(0, 3, 16))
  wall = np.stack([xs.ravel(), np.full(xs.size, 1.0), zs.ravel()], -1)
  cfg = dataclasses.replace(CFG, margin_m=2.5, clearance_m=0.3)
  free = sampler.sample(walk_labels(), cfg, seed=0, points=wall)["train"]
  blocked = sampler.sample(walk_labels(), cfg, seed=0)["train"]
  assert free.nodes[:, 1].max() < 1.0 - 0.3  # nothing in or beyond the wall
  assert blocked.nodes[:, 1].max() > 1.5     # without it, nodes go there
  assert cKDTree(wall).query(free.nodes)[0].min() > 0.3


def test_non_metric_scene_scales_lengths_by_camera_spacing():
  labels = walk_labels()
  scaled = labels.copy()
  scaled[:, :3] *= 0.01  # same walk in centimetre-ish arbitrary units
  a = sampler.sample(labels, CFG, 0, metric=False)["train"]
  b = sampler.sample(scaled, CFG, 0, metric=False)["train"]
  np.testing.assert_allclose(b.nodes, a.nodes * 0.01, atol=1e-9)


def test_everything_blocked_is_a_clear_error():
  pts = np.stack(np.meshgrid(np.linspace(-4, 24, 60), np.linspace(-4, 4, 20),
                             np.linspace(0, 3, 8)), -1).reshape(-1, 3)
  with pytest.raises(sampler.SamplerError, match="blocked"):
    sampler.sample(walk_labels(), CFG, 0, points=pts)


def test_yaw_window_keeps_yaws_near_the_walked_headings():
  """yaw_window_deg=45 squeezes the sphere's 12 yaws into +-45 deg of the
  nearest train camera's heading (a curving walk, so headings vary), and
  testB's random yaws too; 180 (the default) leaves the sphere all round."""
  n = 60
  t = np.linspace(0, np.pi, n)
  p = np.stack([10 * np.cos(t), 10 * np.sin(t), np.full(n, 1.6)], -1)
  heading = geometry.wrap_deg(np.degrees(t))  # turns half a circle
  pyr = np.stack([np.zeros(n), heading, np.zeros(n)], -1)
  labels = geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)
  narrow = sampler.sample(labels, dataclasses.replace(CFG, yaw_window_deg=45.0),
                          seed=0)
  for split in ("train", "testB"):
    r_wc, pos = geometry.pose_from_label(narrow[split].labels)
    yaw = geometry.euler_from_matrix(r_wc)[:, 1]
    _, nearest = cKDTree(p).query(pos, k=1)
    off = np.abs(geometry.wrap_deg(yaw - heading[nearest]))
    assert off.max() <= 45.0 + 1e-6, split
    if split == "train":  # still 12 distinct yaw steps, 7.5 deg apart
      assert len(np.unique(np.round(off, 3))) >= 6
  r_wc, pos = geometry.pose_from_label(
      sampler.sample(labels, CFG, seed=0)["train"].labels)
  yaw = geometry.euler_from_matrix(r_wc)[:, 1]
  _, nearest = cKDTree(p).query(pos, k=1)
  assert np.abs(geometry.wrap_deg(yaw - heading[nearest])).max() > 150.0


def test_pitch_and_roll_follow_the_nearest_camera():
  """An orbit-like capture that pitches from 30 down at one end of the line
  to 60 down at the other, rolling 3 deg: the photos' pitch sits about the
  nearest camera's (+-10 steps), not about one median for the scene, and
  their roll is that camera's."""
  n = 40
  p = np.stack([np.linspace(0, 20, n), np.zeros(n), np.full(n, 3.0)], -1)
  pyr = np.stack([np.linspace(-30, -60, n), np.zeros(n), np.full(n, 3.0)], -1)
  train = geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)
  out = sampler.sample(train, CFG, seed=0)
  for split in ("train", "testB"):
    r_wc, pos = geometry.pose_from_label(out[split].labels)
    got = geometry.euler_from_matrix(r_wc)
    near = pyr[cKDTree(p).query(pos)[1]]
    off = got[:, 0] - near[:, 0]
    limit = 10.0 if split == "train" else CFG.pitch_range_deg
    assert np.abs(off).max() <= limit + 1e-6
    assert abs(np.median(off)) < 1.0
    if split == "train":  # the fixed sphere's rolls (0) about the camera's
      np.testing.assert_allclose(got[:, 2], near[:, 2], atol=1e-6)
    # The photos span the capture's pitches, not one median's +-10.
    assert got[:, 0].max() > -25 and got[:, 0].min() < -65


def test_roll_jitter_spreads_train_rolls_apart_from_position():
  """roll_jitter_deg=5: a walk held level gives train rolls over +-5,
  spread at each node (not a function of where the photo stands), while
  the grid and yaws stay the ones without jitter; testB's places and yaws
  stay too, and its rolls widen to the train photos' +-5."""
  plain = sampler.sample(walk_labels(), CFG, seed=0)
  jittered = sampler.sample(walk_labels(),
                            dataclasses.replace(CFG, roll_jitter_deg=5.0), 0)
  r_wc, p = geometry.pose_from_label(jittered["train"].labels)
  roll = geometry.euler_from_matrix(r_wc)[:, 2]
  assert np.abs(roll).max() <= 5.0 + 1e-6 and roll.std() > 2.0
  node = np.unique(p, axis=0, return_inverse=True)[1].ravel()
  assert np.median([roll[node == k].std() for k in range(node.max() + 1)]) > 2
  np.testing.assert_array_equal(plain["train"].nodes, jittered["train"].nodes)
  np.testing.assert_array_equal(plain["testB"].labels[:, :3],
                                jittered["testB"].labels[:, :3])
  euler = lambda s: geometry.euler_from_matrix(  # pylint: disable=g-long-lambda
      geometry.pose_from_label(s["testB"].labels)[0])
  np.testing.assert_allclose(euler(plain)[:, 1], euler(jittered)[:, 1],
                             atol=1e-6)
  np.testing.assert_allclose(euler(plain)[:, 2], 0.0, atol=1e-6)
  assert np.abs(euler(jittered)[:, 2]).max() <= 5.0 + 1e-6
  assert euler(jittered)[:, 2].std() > 2.0
  yaw = lambda s: geometry.euler_from_matrix(  # pylint: disable=g-long-lambda
      geometry.pose_from_label(s["train"].labels)[0])[:, 1]
  np.testing.assert_allclose(yaw(plain), yaw(jittered), atol=1e-6)


def test_position_jitter_fills_the_cells_and_keeps_clear_of_walls():
  """position_jitter=0.5: train positions spread over whole cells (not a
  few nodes), each within half a step of its node in x and y and at its
  height; the moves respect the wall; testB stays as it was."""
  xs, zs = np.meshgrid(np.linspace(-3, 23, 130), np.linspace(0, 3, 16))
  wall = np.stack([xs.ravel(), np.full(xs.size, 1.0), zs.ravel()], -1)
  cfg = dataclasses.replace(CFG, margin_m=2.5, clearance_m=0.3)
  plain = sampler.sample(walk_labels(), cfg, seed=0, points=wall)
  moved = sampler.sample(walk_labels(), dataclasses.replace(
      cfg, position_jitter=0.5), seed=0, points=wall)
  _, p0 = geometry.pose_from_label(plain["train"].labels)
  _, p1 = geometry.pose_from_label(moved["train"].labels)
  spacing = plain["train"].spacing
  assert len(np.unique(p0, axis=0)) == len(plain["train"].nodes)
  # (Moves into or behind the wall, 1 m off the walk, are refused.)
  assert len(np.unique(p1, axis=0)) > 0.75 * len(p1)
  offset = p1 - p0
  assert np.abs(offset[:, :2]).max() <= 0.5 * spacing + 1e-9
  assert np.abs(offset[:, :2]).mean() > 0.2 * spacing  # uniform: 0.25
  np.testing.assert_array_equal(offset[:, 2], 0.0)
  assert cKDTree(wall).query(p1)[0].min() > 0.3
  assert p1[:, 1].max() < 1.0
  np.testing.assert_array_equal(plain["testB"].labels, moved["testB"].labels)
  # The nearest testB position is nearer on average once the cells fill.
  _, pb = geometry.pose_from_label(plain["testB"].labels)
  near = lambda p: np.median(cKDTree(p).query(pb)[0])  # pylint: disable=g-long-lambda
  assert near(p1) < 0.8 * near(p0)


def test_override_sets_fields_and_names_the_bad_one():
  cfg = sampler.override(CFG, "roll_jitter_deg=5, pitches_deg=-5:0:5,"
                         "random=true,orientations=12")
  assert cfg.roll_jitter_deg == 5.0 and cfg.pitches_deg == (-5.0, 0.0, 5.0)
  assert cfg.random is True and cfg.orientations == 12
  assert sampler.override(CFG, "") == CFG
  with pytest.raises(sampler.SamplerError, match="did you mean roll_jitter_deg"):
    sampler.override(CFG, "roll_jiter_deg=5")
  with pytest.raises(sampler.SamplerError, match="'x' is not a float"):
    sampler.override(CFG, "roll_jitter_deg=x")
  with pytest.raises(sampler.SamplerError, match="not a field=value"):
    sampler.override(CFG, "roll_jitter_deg")


def test_testb_tilts_stay_within_what_the_train_photos_show():
  """testB's pitch and roll (fixed mode) span the train sphere's, not the
  random mode's +-15 / +-5: the demo's testB rolled +-5 deg while no train
  photo rolled, and its roll error (2.4 deg) was that spread. "ranges"
  keeps the old draw; its places and yaws are the same either way."""
  span = sampler.sample(walk_labels(), CFG, seed=0)
  ranges = sampler.sample(walk_labels(), dataclasses.replace(
      CFG, testb_orientations="ranges"), seed=0)
  e_span, e_ranges = (geometry.euler_from_matrix(geometry.pose_from_label(
      s["testB"].labels)[0]) for s in (span, ranges))
  assert np.abs(e_span[:, 0]).max() <= 10.0 + 1e-6  # pitches -10..10
  assert e_span[:, 0].std() > 4.0  # drawn over the span, not on its steps
  np.testing.assert_allclose(e_span[:, 2], 0.0, atol=1e-6)  # rolls (0,)
  assert np.abs(e_ranges[:, 0]).max() > 10.0
  assert np.abs(e_ranges[:, 2]).max() > 4.0
  np.testing.assert_allclose(e_span[:, 1], e_ranges[:, 1], atol=1e-6)
  np.testing.assert_array_equal(span["testB"].labels[:, :3],
                                ranges["testB"].labels[:, :3])
  np.testing.assert_array_equal(span["train"].labels, ranges["train"].labels)
  with pytest.raises(sampler.SamplerError, match="testb_orientations"):
    sampler.sample(walk_labels(), dataclasses.replace(
        CFG, testb_orientations="sphere"), seed=0)
