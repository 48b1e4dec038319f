"""Losses: the paper's weighted Euclidean (as Caffe computes it), angle
wrapping, PoseNet's loss, learned weighting and aux heads by key."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from posejax.training import losses


def _cfg(**kw):
  c = dict(name="euclidean", kind="squared", w=(1.0,) * 6, wrap_angles=True,
           beta=500.0, learn_weights=False, init_s_x=0.0, init_s_q=-3.0,
           aux_weights={})
  c.update(kw)
  return ml_collections.ConfigDict(c)


def test_squared_is_caffes_euclidean_loss():
  rng = np.random.default_rng(0)
  pred, target = rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
  loss, _, _ = losses.euclidean(jnp.asarray(pred), jnp.asarray(target))
  # Caffe EuclideanLossLayer: 1/(2N) sum_n ||pred_n - target_n||^2.
  assert float(loss) == pytest.approx(np.sum((pred - target) ** 2) / 10, rel=1e-5)


def test_norm_kind_and_per_dimension_weights():
  pred = jnp.zeros((2, 6))
  target = jnp.asarray([[3.0, 4.0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 10.0]])
  loss, _, _ = losses.euclidean(pred, target, w=(1, 1, 1, 1, 1, 0.5),
                                kind="norm")
  assert float(loss) == pytest.approx((5.0 + 5.0) / 2, rel=1e-5)


def test_angle_residuals_wrap_behind_a_switch():
  pred = jnp.asarray([[0, 0, 0, 0, 179.0, 0]])
  target = jnp.asarray([[0, 0, 0, 0, -179.0, 0]])
  wrapped, _, _ = losses.euclidean(pred, target, kind="norm")
  literal, _, _ = losses.euclidean(pred, target, kind="norm", wrap_angles=False)
  assert float(wrapped) == pytest.approx(2.0, abs=1e-4)
  assert float(literal) == pytest.approx(358.0, abs=1e-3)


def test_posenet_loss_normalizes_the_target_quaternion():
  target = jnp.asarray([[1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 0.0]])  # |q| = 2
  pred = jnp.asarray([[1.0, 2.0, 7.0, 1.0, 0.0, 0.0, 0.0]])
  loss, lx, lq = losses.posenet(pred, target, beta=100.0)
  assert float(lx) == pytest.approx(4.0, abs=1e-4)
  assert float(lq) == pytest.approx(0.0, abs=1e-4)
  assert float(loss) == pytest.approx(4.0, abs=1e-2)


def test_learned_weighting_is_kendall_2017():
  c = _cfg(name="posenet", kind="norm", learn_weights=True)
  params = {"s_x": jnp.asarray(0.5), "s_q": jnp.asarray(-1.0)}
  pred = jnp.asarray([[0.0, 0, 0, 1, 0, 0, 0]])
  target = jnp.asarray([[3.0, 4, 0, 0, 1, 0, 0]])
  kind = losses.target_kind(c)
  got = losses.head_loss(pred, target, c, kind, params)[0]
  lq = np.sqrt(2.0)
  assert float(got) == pytest.approx(5 * np.exp(-0.5) + 0.5 + lq * np.exp(1.0) - 1.0,
                                     rel=1e-5)
  g = jax.grad(lambda p: losses.head_loss(pred, target, c, kind, p)[0])(params)
  assert float(g["s_x"]) != 0 and float(g["s_q"]) != 0


def test_aux_heads_are_weighted_by_key_and_a_typo_is_an_error():
  labels = np.zeros((2, 10), np.float32)
  labels[:, 3] = 1.0
  pose = jnp.zeros((2, 6))
  extras = {"aux1": jnp.ones((2, 6)), "pre_logits": jnp.ones((2, 8))}
  total, parts = losses.total_loss(pose, extras, jnp.asarray(labels),
                                   _cfg(aux_weights={"aux1": 0.3}), "pose6")
  assert float(parts["main"]) == pytest.approx(0.0, abs=1e-6)
  assert float(total) == pytest.approx(0.3 * 6 / 2, rel=1e-5)
  with pytest.raises(KeyError, match="aux3"):
    losses.total_loss(pose, extras, jnp.asarray(labels),
                      _cfg(aux_weights={"aux3": 0.3}), "pose6")


def test_standardized_units_share_a_scale_within_each_unit_group():
  # Targets' std: x 13 m, y 3 m, z 0.03 m; pitch 8 deg, roll 0.4 deg;
  # sin/cos 0.5. A 2 cm height error must not cost what 9 m along x does.
  std = jnp.asarray([13.0, 3.0, 0.03, 8.0, 0.5, 0.5, 0.4])
  s = np.asarray(losses.group_scale(std, "pose7sc"))
  pos = np.sqrt(np.mean(np.square([13.0, 3.0, 0.03])))
  deg = np.sqrt(np.mean(np.square([8.0, 0.4])))
  np.testing.assert_allclose(s, [pos, pos, pos, deg, 0.5, 0.5, deg], rtol=1e-6)
  z_err = jnp.asarray([[0, 0, 0.02, 0, 0, 0, 0.0]])
  x_err = jnp.asarray([[9.0, 0, 0, 0, 0, 0, 0.0]])
  zero = jnp.zeros((1, 7))
  cost = lambda e: float(losses.euclidean(e, zero, target_kind="pose7sc",
                                          units="standardized", scale=std)[0])
  assert cost(z_err) < 1e-4 * cost(x_err)


def test_units_change_only_the_angle_dimensions_scale():
  pred = jnp.asarray([[1.0, 0, 0, 0, 0, 90.0]])
  zero = jnp.zeros((1, 6))
  raw = losses.residual(pred, zero, "pose6", units="raw")
  rad = losses.residual(pred, zero, "pose6", units="radians")
  np.testing.assert_allclose(np.asarray(raw)[0], [1, 0, 0, 0, 0, 90])
  np.testing.assert_allclose(np.asarray(rad)[0], [1, 0, 0, 0, 0, np.pi / 2],
                             rtol=1e-6)
  with pytest.raises(ValueError, match="std"):
    losses.residual(pred, zero, "pose6", units="standardized")


def test_w_applies_to_each_target_dimension_by_its_pose_dimension():
  # yaw's weight goes to both its sin and cos; roll's to roll.
  pred = jnp.asarray([[0, 0, 0, 0, 1.0, 1.0, 1.0]])
  zero = jnp.zeros((1, 7))
  loss, lx, lq = losses.euclidean(pred, zero, w=(1, 1, 1, 1, 2.0, 3.0),
                                  target_kind="pose7sc", kind="squared")
  assert float(lx) == 0.0
  assert float(loss) == pytest.approx((4 + 4 + 9) / 2, rel=1e-6)


def test_rotation_choice_sets_the_target_kind():
  assert losses.target_kind(_cfg()) == "pose6"  # the paper's, by default
  assert losses.target_kind(_cfg(rotation="yaw_sincos")) == "pose7sc"
  assert losses.target_kind(_cfg(rotation="quat")) == "pose7"
  assert losses.target_kind(_cfg(name="posenet", rotation="euler")) == "pose7"
  with pytest.raises(ValueError, match="rotation"):
    losses.target_kind(_cfg(rotation="euler_xyz"))
