"""Localization metrics: the numbers every results table is made of."""

import numpy as np
import pytest

from posejax import geometry
from posejax.eval import metrics


def _rows(r_wc, p):
  return geometry.label_from_pose(r_wc, p)


def _axis_angle(axis, deg):
  axis = np.asarray(axis, np.float64)
  axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
  half = np.deg2rad(np.asarray(deg))[..., None] / 2
  q = np.concatenate([np.cos(half), np.sin(half) * axis], -1)
  return geometry.matrix_from_quat(q)


def test_errors_recover_known_offsets_and_angles():
  rng = np.random.default_rng(0)
  n = 200
  r_true = geometry.random_rotations(n, rng)
  p_true = rng.normal(size=(n, 3)) * 20
  dist = rng.uniform(0, 3, n)
  angle = rng.uniform(0, 170, n)
  direction = rng.normal(size=(n, 3))
  direction /= np.linalg.norm(direction, axis=1, keepdims=True)
  r_pred = _axis_angle(rng.normal(size=(n, 3)), angle) @ r_true
  pos, rot = metrics.errors(_rows(r_pred, p_true + dist[:, None] * direction),
                            _rows(r_true, p_true))
  np.testing.assert_allclose(pos, dist, atol=1e-9)
  np.testing.assert_allclose(rot, angle, atol=1e-6)


def test_rotation_error_is_geodesic_not_euler_difference():
  # yaw 179 vs -179 is 2 degrees apart, not 358; pitch near the pole too.
  pyr = np.array([[10.0, 179.0, 0.0], [89.5, 30.0, 0.0]])
  pyr2 = np.array([[10.0, -179.0, 0.0], [89.5, -150.0, 0.0]])
  p = np.zeros((2, 3))
  _, rot = metrics.errors(_rows(geometry.matrix_from_euler(pyr), p),
                          _rows(geometry.matrix_from_euler(pyr2), p))
  # Yaw turns about the vertical, so a yaw change is the geodesic angle.
  assert rot[0] == pytest.approx(2.0, abs=1e-9)
  # Near the pole a 180 deg yaw change moves the optical axis by only 1 deg
  # but turns the image upside down: the rotation error is the full 180.
  assert rot[1] == pytest.approx(180.0, abs=1e-6)


def test_summary_medians_means_and_recalls():
  pos = np.array([0.1, 0.3, 0.6, 2.0, 10.0])
  rot = np.array([0.5, 1.5, 4.0, 9.0, 1.0])
  s = metrics.summarize(pos, rot)
  assert s["count"] == 5
  assert s["median_position_m"] == pytest.approx(0.6)
  assert s["median_rotation_deg"] == pytest.approx(1.5)
  assert s["mean_position_m"] == pytest.approx(np.mean(pos))
  assert s["mean_rotation_deg"] == pytest.approx(np.mean(rot))
  # Both thresholds must hold: 10 m / 1 deg passes no position threshold.
  assert s["recall_0.25m_2deg"] == pytest.approx(1 / 5)
  assert s["recall_0.5m_5deg"] == pytest.approx(2 / 5)
  assert s["recall_1m_1deg"] == pytest.approx(1 / 5)
  assert s["recall_5m_10deg"] == pytest.approx(4 / 5)
  # Thresholds are inclusive.
  edge = metrics.summarize(np.array([0.25]), np.array([2.0]))
  assert edge["recall_0.25m_2deg"] == 1.0


def test_non_unit_quaternions_and_sign_do_not_matter():
  rng = np.random.default_rng(1)
  r = geometry.random_rotations(10, rng)
  p = rng.normal(size=(10, 3))
  true = _rows(r, p)
  pred = true.copy()
  pred[:, 3:7] *= -3.0  # a regressor's raw quaternion: unnormalized, q ~ -q
  pos, rot = metrics.errors(pred, true)
  np.testing.assert_allclose(pos, 0, atol=1e-12)
  np.testing.assert_allclose(rot, 0, atol=1e-5)


def test_bad_input_is_an_error():
  good = np.zeros((3, 10))
  good[:, 3] = 1
  with pytest.raises(ValueError, match="label-row"):
    metrics.errors(good[:, :7], good[:, :7])
  bad = good.copy()
  bad[1, 0] = np.nan
  with pytest.raises(ValueError, match="not finite"):
    metrics.errors(bad, good)
  with pytest.raises(ValueError, match="at least one"):
    metrics.summarize(np.zeros(0), np.zeros(0))


def test_cdf_is_monotone_and_ends_at_one():
  v, f = metrics.cdf([3.0, 1.0, 2.0])
  np.testing.assert_array_equal(v, [1, 2, 3])
  np.testing.assert_allclose(f, [1 / 3, 2 / 3, 1])


def test_angle_errors_name_the_angle_that_is_off():
  """Roll 3 deg off (and yaw across the +-180 wrap, 2 deg) is read as such,
  where the geodesic error alone cannot tell which angle was missed."""
  true_pyr = np.array([[5.0, 179.0, 1.0], [-10.0, 30.0, 0.0]])
  pred_pyr = true_pyr + [[0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]
  rows = [geometry.label_from_pose(geometry.matrix_from_euler(pyr),
                                   np.zeros((2, 3)))
          for pyr in (pred_pyr, true_pyr)]
  np.testing.assert_allclose(metrics.angle_errors(*rows),
                             [[0, 2, 0], [0, 0, 3]], atol=1e-9)
  s = metrics.summarize_angles(*rows)
  assert s["median_abs_roll_deg"] == pytest.approx(1.5)
  assert s["median_abs_yaw_deg"] == pytest.approx(1.0)
