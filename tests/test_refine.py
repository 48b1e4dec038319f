"""Render and refine (posejax.eval.refine) on the room scene's dense model."""

import ml_collections
import numpy as np
import pytest

from posejax import geometry
from posejax import shards
from posejax.eval import evaluation
from posejax.eval import refine

from test_dense import room_with_dense  # pylint: disable=g-bad-import-order


class Nudged:
  """A stand-in regressor: each true label moved by a fixed pose error."""

  def __init__(self, scene, move_m, turn_deg):
    self.config = ml_collections.ConfigDict({
        "scene_dir": str(scene), "preset": "tiny", "model": {"name": "nudged"}})
    self.data = shards.ShardedSplit(scene / "shards", "testA")
    self.move, self.turn = move_m, turn_deg
    self.batch_size = 8

  def __call__(self, images):
    rows = {bytes(self.data[i]["image"]): self.data[i]["pose"]
            for i in range(len(self.data))}
    out = []
    for im in images:
      r_wc, p = geometry.pose_from_label(rows[bytes(np.asarray(im))])
      pyr = geometry.euler_from_matrix(r_wc) + [0.0, self.turn, 0.0]
      out.append(geometry.label_from_pose(geometry.matrix_from_euler(pyr),
                                          p + [self.move, 0.0, 0.0]))
    return np.stack(out)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
  return room_with_dense(tmp_path_factory)


def test_refine_pulls_a_nearby_pose_onto_the_truth(room, tmp_path):
  nudged = Nudged(room, 0.25, 4.0)
  before = evaluation.evaluate(nudged, tmp_path, "testA", progress=False)
  refiner = refine.Refiner(nudged, upsample=4)
  try:
    after = evaluation.evaluate(refiner, tmp_path, "testA", progress=False)
  finally:
    refiner.close()
  assert before["median_position_m"] > 0.24
  assert after["refine"]["refined_fraction"] >= 0.75
  assert after["median_position_m"] < 0.25 * before["median_position_m"]
  assert after["median_rotation_deg"] < 0.25 * before["median_rotation_deg"]
  # Scored under its own name, beside the unrefined predictions.
  assert (tmp_path / "eval" / "testA_refined.json").exists()
  assert (tmp_path / "eval" / "testA.json").exists()


def test_a_pose_that_sees_nothing_keeps_its_prediction(room):
  nudged = Nudged(room, 30.0, 0.0)  # outside the room, facing away
  refiner = refine.Refiner(nudged, upsample=4)
  try:
    images = np.stack([nudged.data[i]["image"] for i in range(2)])
    np.testing.assert_allclose(refiner(images), nudged(images))
    assert refiner.stats == [0, 0]
  finally:
    refiner.close()


def test_ratio_matches_are_mutual_and_distinct():
  rng = np.random.default_rng(0)
  a = rng.normal(size=(50, 16))
  a /= np.linalg.norm(a, axis=1, keepdims=True)
  b = a[::-1] + rng.normal(scale=0.01, size=a.shape)
  b /= np.linalg.norm(b, axis=1, keepdims=True)
  ia, ib = refine.ratio_matches(a, b)
  assert len(ia) == 50 and (ib == 49 - ia).all()
  # A descriptor with two equally near neighbours fails the ratio test.
  ia, _ = refine.ratio_matches(a[:1], np.concatenate([a[:1], a[:1]]))
  assert len(ia) == 0
