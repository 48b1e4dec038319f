"""Pair selection: O(n) pairs, the method auto picks, and pairs that join
the cameras that see the same thing (by sequence, pose or descriptor)."""

from __future__ import annotations

import numpy as np
import pytest

from posejax import geometry
from posejax.scene import pairing


def ring(n: int):
  """n cameras on a 20 m circle looking along it: {name: (R_WC, centre)}."""
  t = np.linspace(0, 2 * np.pi, n, endpoint=False)
  p = np.stack([20 * np.cos(t), 20 * np.sin(t), np.full(n, 1.6)], -1)
  yaw = np.degrees(t) + 90.0  # heading along the circle (yaw 0 looks along +y)
  pyr = np.stack([np.zeros(n), geometry.wrap_deg(yaw + 90.0), np.zeros(n)], -1)
  r = geometry.matrix_from_euler(pyr)
  return {f"img_{i:04d}": (r[i], p[i]) for i in range(n)}


def test_numbered_names_are_a_sequence_and_sort_by_number():
  names = ["IMG_10.JPG", "IMG_9.JPG", "IMG_100.JPG"]
  assert pairing.is_sequence(names)
  assert pairing.sequence_order(names) == ["IMG_9.JPG", "IMG_10.JPG",
                                           "IMG_100.JPG"]
  assert not pairing.is_sequence(["a1", "b2", "a3"])       # two prefixes
  assert not pairing.is_sequence(["IMG_1", "IMG_01"])      # one number twice
  assert not pairing.is_sequence(["dog", "cat"])
  assert pairing.sequence_order(["b", "a"]) == ["b", "a"]


def test_auto_picks_by_size_poses_and_order():
  assert pairing.choose(30, "auto", False, False, 30) == "exhaustive"
  assert pairing.choose(31, "auto", True, True, 30) == "poses"
  assert pairing.choose(31, "auto", True, False, 30) == "sequential"
  assert pairing.choose(31, "auto", False, False, 30) == "retrieval"
  assert pairing.choose(5, "retrieval", False, False, 30) == "retrieval"
  with pytest.raises(pairing.PairingError, match="use one of"):
    pairing.choose(5, "vocab_tree", False, False, 30)


@pytest.mark.parametrize("n", [100, 400])
def test_pose_pairs_grow_linearly_and_join_neighbours(n):
  poses = ring(n)
  names = list(poses)
  train, test = names[::2], names[1::2]
  pairs = pairing.select(train, test, names, "poses", overlap=4, k=6,
                         loop_k=0, poses=poses)
  assert len(pairs) <= len(train) * 6 + len(test) * 8
  pairs = {frozenset(p) for p in pairs}
  for i in range(len(train)):  # each train camera with the next round
    assert {train[i], train[(i + 1) % len(train)]} in pairs
  for i, q in enumerate(test):  # each test frame with its two neighbours
    assert {q, train[i]} in pairs and {q, train[(i + 1) % len(train)]} in pairs


def test_pose_pairs_prefer_the_same_view_direction():
  """Two cameras at one place looking opposite ways share nothing: a
  camera 3 spacings away looking the same way is nearer."""
  eye = np.eye(3)
  back = geometry.matrix_from_euler(np.array([0.0, 180.0, 0.0])) @ eye
  c = np.array([[0, 0, 0], [0.01, 0, 0], [3, 0, 0], [6, 0, 0]], float)
  r = np.stack([geometry.matrix_from_euler(np.zeros(3)), back,
                geometry.matrix_from_euler(np.zeros(3)),
                geometry.matrix_from_euler(np.zeros(3))])
  d = pairing.pose_distance(c, r[:, :, 2])
  assert pairing.nearest(d, 1, exclude_self=True)[0, 0] == 2


def test_retrieval_joins_images_of_the_same_place():
  """Images drawn from 10 places (a shared set of features each, plus
  noise): each image's retrieved neighbours are from its own place."""
  rng = np.random.default_rng(0)
  places = [rng.integers(0, 256, (300, 128)) for _ in range(10)]
  images, place_of = [], []
  for k in range(60):
    base = places[k % 10][rng.choice(300, 200, replace=False)]
    noisy = np.clip(base + rng.normal(0, 12, base.shape), 0, 255)
    images.append(noisy.astype(np.uint8))
    place_of.append(k % 10)
  g = pairing.vlad(images, clusters=16)
  assert g.shape == (60, 16 * 128)
  np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, rtol=1e-5)
  idx = pairing.nearest(-(g @ g.T), 5, exclude_self=True)
  same = np.mean([place_of[j] == place_of[i] for i, row in enumerate(idx)
                  for j in row])
  assert same > 0.95
  names = [f"im{k}" for k in range(60)]
  pairs = pairing.select(names[:50], names[50:], names, "retrieval", k=5,
                         descriptors=lambda ns: dict(zip(names, g)))
  assert len(pairs) <= 50 * 5 + 10 * 16


def test_loop_closure_by_retrieval_beyond_all_pairs_of_keyframes():
  """A sequence of 400 frames that returns to its start: 40 keyframes, too
  many to match all against all, so each keyframe takes its most similar,
  and the last keyframe finds the first."""
  n = 400
  names = [f"f{i:04d}" for i in range(n)]
  angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
  # Descriptors that follow the place on the loop: neighbours are similar.
  g = np.stack([np.cos(angle), np.sin(angle)], -1) @ np.random.default_rng(
      1).normal(size=(2, 64))
  g /= np.linalg.norm(g, axis=1, keepdims=True)
  pairs = pairing.select(names, [], names, "sequential", overlap=5,
                         loop_every=10, loop_k=3,
                         descriptors=lambda ns: dict(zip(names, g)))
  pairs = {frozenset(p) for p in pairs}
  assert {names[0], names[390]} in pairs
  assert len(pairs) <= n * 5 + 40 * 3
  assert len(pairs) < 0.03 * n * (n - 1) / 2  # all pairs: 79,800


def test_missing_poses_or_descriptors_are_named():
  names = [f"a{i}" for i in range(5)]
  with pytest.raises(pairing.PairingError, match="no pose for 5 of 5"):
    pairing.select(names, [], names, "poses", loop_k=0, poses={})
  with pytest.raises(pairing.PairingError, match="descriptors"):
    pairing.select(names, [], names, "retrieval")
  with pytest.raises(pairing.PairingError, match="too few"):
    pairing.vlad([np.zeros((3, 128), np.uint8)], clusters=32)
