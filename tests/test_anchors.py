"""Position and rotation anchors: k-means placement, the soft-argmax decode,
the loss, the stored statistics."""

import json

import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from posejax import geometry, models, shards
from posejax.training import anchors, input_pipeline, losses

import test_train as tt  # pylint: disable=wrong-import-position


def _clusters(rng, centres, n=50, spread=0.05):
  return np.concatenate([c + rng.normal(0, spread, (n, 3)) for c in centres])


def test_fit_finds_the_clusters_and_is_deterministic():
  rng = np.random.default_rng(0)
  centres = np.array([[0, 0, 1.5], [10, 0, 1.5], [0, 8, 1.5], [-6, -6, 2.0]])
  points = _clusters(rng, centres)
  got = anchors.fit(points, 4)
  # Each true centre has one anchor within a few spreads of it.
  d = np.linalg.norm(got[:, None] - centres[None], axis=-1)
  assert sorted(np.argmin(d, axis=0)) == [0, 1, 2, 3]
  assert d.min(axis=0).max() < 0.05
  np.testing.assert_array_equal(got, anchors.fit(points, 4))


def test_fit_with_fewer_places_than_anchors_repeats_them():
  points = np.repeat(np.array([[0.0, 0, 0], [1, 0, 0]]), 5, axis=0)
  got = anchors.fit(points, 3)
  assert got.shape == (3, 3)
  assert {tuple(r) for r in got} == {(0.0, 0, 0), (1.0, 0, 0)}
  with pytest.raises(ValueError, match="k must be >= 1"):
    anchors.fit(points, 0)
  with pytest.raises(ValueError, match="no train positions"):
    anchors.fit(np.zeros((0, 3)), 2)


def test_nearest_agrees_between_numpy_and_jax():
  rng = np.random.default_rng(1)
  p, a = rng.normal(size=(20, 3)), rng.normal(size=(5, 3))
  want = anchors.nearest(p, a)
  got = anchors.nearest(jnp.asarray(p), jnp.asarray(a))
  np.testing.assert_array_equal(np.asarray(got), want)
  brute = [int(np.argmin([np.linalg.norm(x - c) for c in a])) for x in p]
  np.testing.assert_array_equal(want, brute)


def test_decode_picks_the_anchor_its_logits_choose_in_metres():
  a = np.array([[0.0, 0, 1], [10, 0, 1], [0, 10, 1]], np.float32)
  shift = jnp.asarray([3.0, 3, 1, 0, 0, 0], jnp.float32)
  scale = jnp.asarray([5.0, 5, 1, 1, 1, 1], jnp.float32)
  target = jnp.zeros((2, 6))
  logits = jnp.asarray([[50.0, 0, 0], [0, 0, 50.0]])
  raw = jnp.concatenate([target, logits], axis=1)
  sets = (anchors.AnchorSet("position", (0, 1, 2), a),)
  pose, extras, out_logits = models.decode_outputs(
      raw, {"aux1": raw, "pre_logits": jnp.ones((2, 4))}, shift, scale, sets)
  # A zero offset leaves the chosen anchor; the angles keep their scaling.
  np.testing.assert_allclose(pose[:, :3], a[[0, 2]], atol=1e-4)
  np.testing.assert_allclose(pose[:, 3:], shift[None, 3:].repeat(2, 0))
  np.testing.assert_allclose(extras["aux1"], pose)
  assert extras["pre_logits"].shape == (2, 4)
  assert set(out_logits) == {"main", "aux1"}
  np.testing.assert_array_equal(out_logits["main"]["position"], logits)
  # Even logits answer the anchors' mean; an offset moves it by offset x std.
  even = jnp.concatenate([target.at[:, 0].set(1.0), jnp.zeros((2, 3))], 1)
  pose, _, _ = models.decode_outputs(even, {}, shift, scale, sets)
  np.testing.assert_allclose(pose[0, :3], a.mean(0) + [5.0, 0, 0], atol=1e-4)


def test_rotation_anchors_decode_to_the_heading_their_logits_choose():
  # Yaw anchors at 0, 90 and -135 deg as (sin, cos), beside 2 position ones.
  yaws = np.deg2rad([0.0, 90.0, -135.0])
  centres = np.stack([np.sin(yaws), np.cos(yaws)], 1).astype(np.float32)
  assert anchors.rotation_dims("pose7sc") == (4, 5)
  sets = (anchors.AnchorSet("position", (0, 1, 2),
                            np.array([[0.0, 0, 0], [4, 0, 0]], np.float32)),
          anchors.AnchorSet("rotation", anchors.rotation_dims("pose7sc"),
                            centres))
  shift = jnp.asarray([1.0, 0, 0, 0, 0.2, 0.1, 0], jnp.float32)
  scale = jnp.asarray([2.0, 1, 1, 1, 0.5, 0.5, 1], jnp.float32)
  target = jnp.zeros((2, 7))
  pos_logits = jnp.asarray([[50.0, 0], [0, 50.0]])
  rot_logits = jnp.asarray([[0.0, 50, 0], [0, 0, 50.0]])
  raw = jnp.concatenate([target, pos_logits, rot_logits], axis=1)
  pose, _, logits = models.decode_outputs(raw, {}, shift, scale, sets)
  np.testing.assert_array_equal(logits["main"]["rotation"], rot_logits)
  np.testing.assert_allclose(pose[:, 0], [0.0, 4.0], atol=1e-4)
  # With a zero offset each head answers its chosen anchor's heading.
  r, _ = geometry.matrix_from_target(np.asarray(pose, np.float64), "pose7sc")
  np.testing.assert_allclose(geometry.euler_from_matrix(r)[:, 1],
                             [90.0, -135.0], atol=1e-3)


def test_rotation_anchors_sit_on_the_targets_own_rotation_part():
  assert anchors.rotation_dims("pose7") == (3, 4, 5, 6)  # the quaternion
  config = ml_collections.ConfigDict(dict(anchors=0, rotation_anchors=2))
  with pytest.raises(ValueError, match="pose6 target has no unitless"):
    anchors.fit_sets(np.zeros((4, 6)), "pose6", config)
  with pytest.raises(ValueError, match="rotation_anchors=2 needs as many"):
    anchors.from_stats(config, {"rotation_anchors": [[0.0, 1.0]]}, "pose7sc")
  # Two headings, 170 deg apart, each a cluster: one anchor on each.
  yaw = np.deg2rad(np.r_[np.full(10, 80.0), np.full(10, -110.0)])
  t = np.zeros((20, 7))
  t[:, 4], t[:, 5] = np.sin(yaw), np.cos(yaw)
  got = np.asarray(anchors.fit_sets(t, "pose7sc", config)["rotation_anchors"])
  want = {(round(np.sin(a), 6), round(np.cos(a), 6))
          for a in np.deg2rad([80.0, -110.0])}
  assert {tuple(np.round(g, 6)) for g in got} == want


def test_decode_without_anchors_is_the_target_scaling():
  raw = jnp.arange(12.0).reshape(2, 6)
  shift, scale = jnp.full((6,), 2.0), jnp.full((6,), 3.0)
  pose, extras, logits = models.decode_outputs(raw, {"aux2": raw}, shift,
                                               scale)
  np.testing.assert_allclose(pose, raw * 3 + 2)
  np.testing.assert_allclose(extras["aux2"], raw * 3 + 2)
  assert logits == {}


def _loss_config(**kw):
  c = ml_collections.ConfigDict(dict(
      name="euclidean", kind="squared", w=(1.0,) * 6, rotation="euler",
      units="raw", wrap_angles=True, beta=500.0, learn_weights=False,
      aux_weights={"aux1": 0.3}, anchor_weight=1.0))
  c.update(kw)
  return c


def test_total_loss_adds_each_heads_anchor_cross_entropy():
  labels = np.zeros((4, 10), np.float32)
  labels[:, 3] = 1.0  # identity rotation
  labels[:, 0] = [0.1, 9.0, 11.0, -0.2]  # nearest anchors 0, 1, 1, 0
  a = (anchors.AnchorSet("position", (0, 1, 2),
                         np.array([[0.0, 0, 0], [10, 0, 0]], np.float32)),)
  pose = jnp.asarray(losses.targets(labels, "pose6"))
  uniform = {"main": {"position": jnp.zeros((4, 2))},
             "aux1": {"position": jnp.zeros((4, 2))}}
  plain, _ = losses.total_loss(pose, {"aux1": pose}, labels, _loss_config(),
                               "pose6")
  total, parts = losses.total_loss(pose, {"aux1": pose}, labels,
                                   _loss_config(), "pose6", None, None,
                                   uniform, a)
  np.testing.assert_allclose(parts["main_anchor"], np.log(2), rtol=1e-6)
  np.testing.assert_allclose(total - plain, (1 + 0.3) * np.log(2), rtol=1e-5)
  # Logits that pick each label's nearest anchor cost ~0; the wrong ones a lot.
  right = jnp.asarray([[9.0, -9], [-9, 9], [-9, 9], [9, -9]])
  _, parts = losses.total_loss(pose, {"aux1": pose}, labels, _loss_config(),
                               "pose6", None, None, {"main": {"position": right}}, a)
  assert float(parts["main_anchor"]) < 1e-6
  _, parts = losses.total_loss(pose, {"aux1": pose}, labels, _loss_config(),
                               "pose6", None, None, {"main": {"position": -right}}, a)
  assert float(parts["main_anchor"]) > 17
  # anchor_weight 0 keeps the parts but adds nothing.
  zero, _ = losses.total_loss(pose, {"aux1": pose}, labels,
                              _loss_config(anchor_weight=0.0), "pose6", None,
                              None, uniform, a)
  np.testing.assert_allclose(zero, plain, rtol=1e-6)


def test_total_loss_scores_the_heading_against_its_nearest_rotation_anchor():
  labels = np.zeros((2, 10), np.float32)
  labels[:, 3] = 1.0
  labels[:, 8] = [5.0, 175.0]  # yaw: nearest the 0 and the 180 anchor
  config = _loss_config(rotation="yaw_sincos", aux_weights={"aux1": 0.0})
  centres = np.array([[0.0, 1.0], [0.0, -1.0]], np.float32)  # yaw 0, 180
  a = (anchors.AnchorSet("rotation", (4, 5), centres),)
  pose = jnp.asarray(losses.targets(labels, "pose7sc"))
  right = jnp.asarray([[9.0, -9], [-9, 9]])
  _, parts = losses.total_loss(pose, {}, labels, config, "pose7sc", None,
                               None, {"main": {"rotation": right}}, a)
  assert float(parts["main_rotation_anchor"]) < 1e-6
  assert "main_anchor" not in parts
  _, parts = losses.total_loss(pose, {}, labels, config, "pose7sc", None,
                               None, {"main": {"rotation": -right}}, a)
  assert float(parts["main_rotation_anchor"]) > 17


def test_stats_store_the_anchors_and_refuse_another_count(tmp_path):
  scene = tt.make_scene(tmp_path / "scene", n_train=24, n_test=4, size=16)
  sources = {"synth": shards.ShardedSplit(scene / "synth" / "tiny", "train"),
             "real": shards.ShardedSplit(scene / "shards", "train")}
  work = tmp_path / "work"
  work.mkdir()
  model = ml_collections.ConfigDict(dict(anchors=3, rotation_anchors=2))
  stats = input_pipeline.load_or_compute_stats(work, sources, "pose7sc",
                                               model)
  stored = json.loads((work / "mean.json").read_text())
  assert stored["anchors"] == stats["anchors"]
  assert stored["rotation_anchors"] == stats["rotation_anchors"]
  positions = np.concatenate([s.all_poses()[:, :3] for s in sources.values()])
  np.testing.assert_allclose(stats["anchors"], anchors.fit(positions, 3))
  sincos = input_pipeline.train_targets(list(sources.values()),
                                        "pose7sc")[:, 4:6]
  np.testing.assert_allclose(stats["rotation_anchors"], anchors.fit(sincos, 2))
  sets = anchors.from_stats(model, stats, "pose7sc")
  assert [(s.name, s.dims, s.centres.shape) for s in sets] == [
      ("position", (0, 1, 2), (3, 3)), ("rotation", (4, 5), (2, 2))]
  # A rerun with the same counts reads them back; another count is refused.
  again = input_pipeline.load_or_compute_stats(work, sources, "pose7sc",
                                               model)
  assert again["anchors"] == stats["anchors"]
  for field, name in (("anchors", "position"), ("rotation_anchors",
                                                "rotation")):
    other = ml_collections.ConfigDict(model.to_dict())
    other[field] = 5
    with pytest.raises(input_pipeline.DataError,
                       match=rf"mean.json holds \d {name} anchors.*{field} is 5"):
      input_pipeline.load_or_compute_stats(work, sources, "pose7sc", other)


def test_build_widens_every_head_by_the_anchor_count():
  config = ml_collections.ConfigDict(dict(
      name="googlenet", width=0.125, head_dim=64, dropout=False,
      variant="caffe", norm="none", pool=1, coords=False, anchors=5,
      rotation_anchors=4))
  assert models.build(config, "pose7sc").num_outputs == 7 + 5 + 4
  config.anchors = -1
  with pytest.raises(ValueError, match="model.anchors must be >= 0"):
    models.build(config, "pose7sc")
  config.anchors, config.rotation_anchors = 0, -2
  with pytest.raises(ValueError, match="model.rotation_anchors must be >= 0"):
    models.build(config, "pose7sc")


def test_rotation_anchors_with_the_euler_target_are_refused_with_the_fix():
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  from posejax.training import validation  # pylint: disable=g-import-not-at-top
  config = configlib.load("configs/googlepose.py:preset=demo,scene_dir=x",
                          [("loss.rotation", "euler")])
  with pytest.raises(configlib.ConfigError,
                     match=r"rotation_anchors=16 .* pose6 .* "
                           r"--config.model.rotation_anchors=0"):
    validation.check_config(config, 1, 1)
  config = configlib.load("configs/googlepose.py:preset=demo,scene_dir=x",
                          [("loss.rotation", "euler"),
                           ("model.rotation_anchors", "0")])
  validation.check_config(config, 1, 1)
