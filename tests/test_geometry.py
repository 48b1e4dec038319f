"""The pose conventions of docs/conventions.md, checked against scipy and by round trips."""

import hypothesis
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posejax import camera
from posejax import geometry
from posejax.camera import Pinhole
from posejax.scene import fitting

angle = st.floats(-180.0, 180.0, allow_nan=False)
pitch = st.one_of(st.floats(-90.0, 90.0), st.sampled_from(
    [-90.0, 90.0, 89.99999999999999, -89.99999999999999]))
# Values one ulp either side of the range ends found real rounding bugs.
edge_angle = st.one_of(angle, st.sampled_from(
    [-180.0, 180.0, 0.0, -179.99999999999997, 179.99999999999997, 1e-17]))
pyr_strategy = st.tuples(pitch, edge_angle, edge_angle).map(np.array)


def scipy_matrix(pyr):
  """The Euler formula of docs/conventions.md, verbatim."""
  pyr = np.asarray(pyr)
  ypr = pyr[..., [1, 0, 2]]
  return Rotation.from_euler("ZXY", ypr, degrees=True).as_matrix() @ geometry.R0


def test_matches_design_formula_on_10000_random_poses():
  rng = np.random.default_rng(0)
  pyr = np.stack([rng.uniform(-90, 90, 10_000), rng.uniform(-180, 180, 10_000),
                  rng.uniform(-180, 180, 10_000)], -1)
  np.testing.assert_allclose(geometry.matrix_from_euler(pyr), scipy_matrix(pyr),
                             atol=1e-9)


def test_level_camera_looks_along_plus_y_and_named_directions():
  r = geometry.matrix_from_euler([0.0, 0.0, 0.0])
  np.testing.assert_allclose(r, geometry.R0, atol=1e-15)
  forward = lambda pyr: geometry.matrix_from_euler(pyr)[:, 2]
  np.testing.assert_allclose(forward([0, 90, 0]), [-1, 0, 0], atol=1e-12)
  assert forward([30, 0, 0])[2] > 0  # pitch > 0 looks up
  down = geometry.matrix_from_euler([0, 0, 0])[:, 1]
  np.testing.assert_allclose(down, [0, 0, -1], atol=1e-15)
  # roll turns about the viewing axis: forward unchanged.
  np.testing.assert_allclose(forward([10, 20, 35]), forward([10, 20, 0]),
                             atol=1e-12)


@hypothesis.given(pyr_strategy)
def test_euler_matrix_round_trip_holds_even_at_gimbal_lock(pyr):
  r = geometry.matrix_from_euler(pyr)
  back = geometry.euler_from_matrix(r)
  np.testing.assert_allclose(geometry.matrix_from_euler(back), r, atol=1e-9)
  assert -90.0 <= back[0] <= 90.0
  assert np.all(back[1:] > -180.0) and np.all(back[1:] <= 180.0), repr(back.tolist())


@hypothesis.given(st.tuples(st.floats(-89.0, 89.0), edge_angle, edge_angle))
def test_euler_angles_are_recovered_away_from_gimbal_lock(pyr):
  back = geometry.euler_from_matrix(geometry.matrix_from_euler(np.array(pyr)))
  np.testing.assert_allclose(geometry.wrap_deg(back - np.array(pyr)), 0,
                             atol=1e-7)


def test_gimbal_lock_keeps_yaw_plus_roll():
  back = geometry.euler_from_matrix(geometry.matrix_from_euler([90, 30, 40]))
  np.testing.assert_allclose(back, [90, 70, 0], atol=1e-9)
  back = geometry.euler_from_matrix(geometry.matrix_from_euler([-90, 30, 40]))
  np.testing.assert_allclose(back, [-90, -10, 0], atol=1e-9)


def test_angles_at_180_map_to_plus_180():
  back = geometry.euler_from_matrix(geometry.matrix_from_euler([0, -180, -180]))
  np.testing.assert_allclose(back, [0, 180, 180], atol=1e-9)
  np.testing.assert_allclose(geometry.wrap_deg([-180, 180, 540, -541, 0.5]),
                             [180, 180, 180, 179, 0.5])
  wrapped = geometry.wrap_deg(np.array([-179.99999999999997, 180.00000000000003,
                                        -180.00000000000003]))
  assert np.all(wrapped > -180) and np.all(wrapped <= 180)


@hypothesis.given(hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)))
def test_quaternion_round_trip_and_sign(q):
  hypothesis.assume(np.linalg.norm(q) > 1e-3)
  r = geometry.matrix_from_quat(q)
  back = geometry.quat_from_matrix(r)
  assert back[0] >= 0
  np.testing.assert_allclose(np.linalg.norm(back), 1.0, atol=1e-12)
  np.testing.assert_allclose(geometry.matrix_from_quat(back), r, atol=1e-9)
  q = q / np.linalg.norm(q)
  assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9


def test_quaternion_matches_scipy_and_colmap_order():
  rng = np.random.default_rng(1)
  r = geometry.random_rotations(1000, rng)
  xyzw = Rotation.from_matrix(r).as_quat()
  wxyz = xyzw[:, [3, 0, 1, 2]] * np.sign(xyzw[:, 3:4])
  np.testing.assert_allclose(geometry.quat_from_matrix(r), wxyz, atol=1e-9)
  # qw == 0 (a half turn): the sign is still unique.
  q = geometry.quat_from_matrix(np.diag([1.0, -1.0, -1.0]))
  np.testing.assert_allclose(q, [0, 1, 0, 0], atol=1e-12)


@hypothesis.given(st.floats(0.0, 180.0), hnp.arrays(
    np.float64, 3, elements=st.floats(-1, 1)))
def test_rotation_error_of_a_known_angle(theta, axis):
  hypothesis.assume(np.linalg.norm(axis) > 1e-2)
  axis = axis / np.linalg.norm(axis)
  rng = np.random.default_rng(2)
  base = geometry.random_rotations(1, rng)[0]
  turn = Rotation.from_rotvec(np.deg2rad(theta) * axis).as_matrix()
  err = geometry.rotation_error_deg(base, base @ turn)
  np.testing.assert_allclose(err, theta, atol=1e-6)


def test_rotation_error_is_symmetric_and_small_angles_are_accurate():
  rng = np.random.default_rng(3)
  a, b = geometry.random_rotations(500, rng), geometry.random_rotations(500, rng)
  np.testing.assert_allclose(geometry.rotation_error_deg(a, b),
                             geometry.rotation_error_deg(b, a), atol=1e-9)
  tiny = Rotation.from_rotvec([1e-7, 0, 0]).as_matrix()
  np.testing.assert_allclose(geometry.rotation_error_deg(np.eye(3), tiny),
                             np.rad2deg(1e-7), rtol=1e-6)


def test_position_error_and_colmap_translation_round_trip():
  rng = np.random.default_rng(4)
  r_cw = geometry.random_rotations(10, rng)
  c = rng.normal(size=(10, 3))
  t = geometry.colmap_t_from_center(r_cw, c)
  np.testing.assert_allclose(geometry.center_from_colmap(r_cw, t), c, atol=1e-12)
  np.testing.assert_allclose(geometry.position_error_m([0, 0, 0], [3, 4, 0]), 5)


def test_opengl_opencv_axes_flip_y_and_z():
  r_gl = geometry.random_rotations(5, np.random.default_rng(5))
  r_cv = geometry.opencv_from_opengl(r_gl)
  np.testing.assert_allclose(r_cv[:, :, 0], r_gl[:, :, 0])
  np.testing.assert_allclose(r_cv[:, :, 1:], -r_gl[:, :, 1:])
  np.testing.assert_allclose(geometry.opengl_from_opencv(r_cv), r_gl)


@hypothesis.settings(deadline=None)
@hypothesis.given(st.floats(0.01, 100.0), st.integers(0, 2**32 - 1))
def test_umeyama_recovers_a_known_similarity_from_noisy_points(scale, seed):
  rng = np.random.default_rng(seed)
  src = rng.normal(size=(200, 3)) * [10, 5, 2]
  rot = geometry.random_rotations(1, rng)[0]
  t = rng.normal(size=3) * 50
  noise = rng.normal(size=src.shape) * 0.01 * scale
  dst = scale * src @ rot.T + t + noise
  s_hat, r_hat, t_hat = fitting.umeyama_sim3(src, dst)
  np.testing.assert_allclose(s_hat, scale, rtol=1e-3)
  assert geometry.rotation_error_deg(r_hat, rot) < 0.05
  np.testing.assert_allclose(t_hat, t, atol=0.05 * scale)


def test_umeyama_rejects_degenerate_points():
  with pytest.raises(ValueError, match="degenerate"):
    fitting.umeyama_sim3(np.ones((5, 3)), np.ones((5, 3)))
  line = np.outer(np.arange(5.0), [1, 2, 3])
  with pytest.raises(ValueError, match="collinear"):
    fitting.umeyama_sim3(line, line)


def test_slerp_ends_and_midpoint():
  rng = np.random.default_rng(6)
  q0, q1 = geometry.random_quats(2, rng)
  np.testing.assert_allclose(geometry.slerp(q0, q1, 0.0),
                             geometry.canonical_quat(q0), atol=1e-12)
  np.testing.assert_allclose(geometry.slerp(q0, q1, 1.0),
                             geometry.canonical_quat(q1), atol=1e-12)
  mid = geometry.slerp(q0, q1, 0.5)
  e0 = geometry.quat_error_deg(q0, mid)
  np.testing.assert_allclose(e0, geometry.quat_error_deg(mid, q1), atol=1e-9)
  np.testing.assert_allclose(2 * e0, geometry.quat_error_deg(q0, q1), atol=1e-9)


def test_mean_rotation_is_the_centre_of_a_symmetric_spread():
  # Turns of +-a about one axis average to the centre; scipy's mean of the
  # same rotations (its quaternion-eigenvector mean) agrees for spreads of a
  # few degrees, whatever the quaternions' signs.
  rng = np.random.default_rng(8)
  centre = geometry.random_rotations(1, rng)[0]
  axis = rng.normal(size=3)
  axis /= np.linalg.norm(axis)
  turns = Rotation.from_rotvec(np.outer([-3.0, 3.0], axis), degrees=True)
  r = centre @ turns.as_matrix()
  np.testing.assert_allclose(geometry.mean_rotation(r), centre, atol=1e-12)
  spread = centre @ Rotation.from_rotvec(
      rng.normal(scale=2.0, size=(5, 3)), degrees=True).as_matrix()
  want = Rotation.from_matrix(spread).mean().as_matrix()
  got = geometry.mean_rotation(spread)
  assert geometry.rotation_error_deg(got, want) < 1e-3
  np.testing.assert_allclose(got @ got.T, np.eye(3), atol=1e-12)
  assert np.linalg.det(got) == pytest.approx(1.0)
  # Along another axis, batched: [frames, members, 3, 3] -> [frames, 3, 3].
  both = np.stack([r, spread[:2]])
  np.testing.assert_allclose(geometry.mean_rotation(both, axis=1)[0], centre,
                             atol=1e-12)


def test_random_rotations_are_uniform():
  r = geometry.random_rotations(20_000, np.random.default_rng(7))
  # For Haar-uniform rotations E[R] = 0 and the angle has density
  # (1 - cos t) / pi, whose mean is pi/2 + 2/pi.
  np.testing.assert_allclose(r.mean(0), 0, atol=0.02)
  angles = np.deg2rad(geometry.rotation_error_deg(np.eye(3), r))
  np.testing.assert_allclose(angles.mean(), np.pi / 2 + 2 / np.pi, atol=0.02)


def test_label_rows_round_trip():
  rng = np.random.default_rng(8)
  r_wc = geometry.random_rotations(50, rng)
  p = rng.normal(size=(50, 3))
  rows = geometry.label_from_pose(r_wc, p)
  r_back, p_back = geometry.pose_from_label(rows)
  np.testing.assert_allclose(r_back, r_wc, atol=1e-9)
  np.testing.assert_allclose(p_back, p)
  r6, p6 = geometry.matrix_from_pose6(geometry.pose6_from_label(rows))
  np.testing.assert_allclose(r6, r_wc, atol=1e-9)
  r7, _ = geometry.matrix_from_pose7(geometry.pose7_from_label(rows))
  np.testing.assert_allclose(r7, r_wc, atol=1e-9)


def test_jax_inputs_give_the_same_answers():
  rng = np.random.default_rng(9)
  pyr = np.stack([rng.uniform(-80, 80, 64), rng.uniform(-180, 180, 64),
                  rng.uniform(-180, 180, 64)], -1).astype(np.float32)
  r_np = geometry.matrix_from_euler(pyr)
  r_jx = geometry.matrix_from_euler(jnp.asarray(pyr))
  assert isinstance(r_jx, type(jnp.zeros(1)))
  np.testing.assert_allclose(np.asarray(r_jx), r_np, atol=1e-5)
  np.testing.assert_allclose(
      np.asarray(geometry.rotation_error_deg(r_jx[:32], r_jx[32:])),
      geometry.rotation_error_deg(r_np[:32], r_np[32:]), atol=2e-2)
  np.testing.assert_allclose(np.asarray(geometry.wrap_deg(jnp.asarray(
      [-180.0, 190.0]))), [180.0, -170.0])
  np.testing.assert_allclose(
      np.asarray(geometry.quat_from_matrix(r_jx)),
      geometry.quat_from_matrix(r_np), atol=1e-5)


def test_look_at_points_the_camera_at_the_target():
  r = camera.look_at([0, 0, 1.5], [10, 0, 1.5])
  np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)
  np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-12)
  np.testing.assert_allclose(geometry.euler_from_matrix(r), [0, -90, 0],
                             atol=1e-9)


@pytest.mark.parametrize("kind", sorted(geometry.TARGET_WIDTH))
def test_every_target_kind_round_trips_to_the_pose(kind):
  rng = np.random.default_rng(10)
  # Pitch inside (-90, 90) and yaw all the way round, +-180 included.
  pyr = np.stack([rng.uniform(-60, 60, 40), rng.uniform(-180, 180, 40),
                  rng.uniform(-30, 30, 40)], -1)
  pyr[:2, 1] = (180.0, -179.999)
  r_wc = geometry.matrix_from_euler(pyr)
  p = rng.normal(size=(40, 3))
  t = geometry.target_from_label(geometry.label_from_pose(r_wc, p), kind)
  assert t.shape == (40, geometry.TARGET_WIDTH[kind])
  assert len(geometry.TARGET_NAMES[kind]) == t.shape[1]
  r_back, p_back = geometry.matrix_from_target(t, kind)
  assert geometry.rotation_error_deg(r_back, r_wc).max() < 1e-6
  np.testing.assert_allclose(p_back, p)


def test_yaw_sincos_has_no_seam_at_180():
  pyr = np.asarray([[0.0, 179.0, 0.0], [0.0, -179.0, 0.0]])
  rows = geometry.label_from_pose(geometry.matrix_from_euler(pyr), np.zeros((2, 3)))
  t = geometry.target_from_label(rows, "pose7sc")
  # 2 degrees apart on the circle, so close as vectors (Euler: 358 apart).
  assert np.abs(t[0] - t[1]).max() < np.deg2rad(2.0) + 1e-9


def test_label_errors_are_distance_and_geodesic_angle():
  r_wc = geometry.matrix_from_euler(np.array([[5.0, 30.0, -2.0]]))
  true = geometry.label_from_pose(r_wc, np.array([[1.0, 2.0, 1.5]]))
  turned = geometry.matrix_from_euler(np.array([[5.0, 40.0, -2.0]]))
  pred = geometry.label_from_pose(turned, np.array([[4.0, 6.0, 1.5]]))
  pos, rot = geometry.label_errors(pred, true)
  np.testing.assert_allclose(pos, [5.0])
  np.testing.assert_allclose(rot, [10.0], atol=1e-6)


def test_unproject_inverts_project_and_colmap_poses_round_trip():
  rng = np.random.default_rng(3)
  cam = Pinhole(64, 48, 50.0, 52.0, 31.5, 24.5)
  r_wc = geometry.random_rotations(1, rng)[0]
  p = rng.normal(size=3)
  points = p + (r_wc @ np.stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20),
                                 rng.uniform(2, 9, 20)])).T
  uv, z = camera.project(cam, r_wc, p, points)
  np.testing.assert_allclose(camera.unproject(cam, r_wc, p, uv, z), points,
                             atol=1e-9)
  r_cw = r_wc.T
  back = geometry.pose_from_colmap(r_cw, geometry.colmap_t_from_center(r_cw, p))
  np.testing.assert_allclose(back[0], r_wc, atol=1e-12)
  np.testing.assert_allclose(back[1], p, atol=1e-12)
