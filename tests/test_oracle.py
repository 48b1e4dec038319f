"""posejax.synth.oracle: a synth set's poses rendered from the true place."""

import json

import numpy as np
import pytest

from posejax import geometry, imaging, shards
from posejax.scene import labels
from posejax.synth import oracle, shaders

procedural = pytest.importorskip("posejax.scene.procedural")
from posejax.scene.procedural import capture  # pylint: disable=g-import-not-at-top,g-bad-import-order


def _rows(r_wc, p):
  return np.stack([geometry.label_from_pose(r, t) for r, t in zip(r_wc, p)])


def _scene(root, source_kind="procedural", label_offset=0.0):
  """A minimal procedural scene dir: the walk's true poses as labels, and a
  synth set 'walk' whose photos are blank and whose poses are walk poses."""
  cam = capture.phone_camera(160, 120)
  shard_cam = imaging.square_camera(cam, 32)
  r_wc, p = capture.walk_poses("stadium", "tiny")
  train = _rows(r_wc[::40], p[::40])
  names = [f"frame_{i:06d}" for i in range(0, len(p), 40)]
  root.mkdir(parents=True)
  meta = {"name": "stadium", "pinhole": cam.to_dict(),
          "shard_camera": shard_cam.to_dict(), "shard_size": 32,
          "source": {"kind": source_kind, "scene": "stadium", "seed": 0,
                     "lighting": "noon"}}
  (root / "scene.json").write_text(json.dumps(meta))
  shifted = train.copy()
  shifted[:, 0] += label_offset
  labels.write(root / "labels" / "train.csv", names, shifted)
  labels.write(root / "labels" / "train_gt.csv", names, train)
  synth = root / "synth" / "walk"
  poses = {"train": _rows(r_wc[5::30], p[5::30]),
           "testB": _rows(r_wc[17::60], p[17::60])}
  for split, rows in poses.items():
    shards.write_shard(synth, split, 0, np.zeros((len(rows), 32, 32, 3)),
                       rows, [f"{split}_{i:05d}" for i in range(len(rows))])
  shards.write_manifest(synth, {"train": 1, "testB": 1}, {
      "image_size": 32, "camera": shard_cam.to_dict(), "config": {"unit": 1.0},
      "variants": {s: ["plain"] * len(r) for s, r in poses.items()}})
  return root, shard_cam, poses


def test_oracle_photos_are_the_true_place_at_the_source_poses(tmp_path):
  root, shard_cam, poses = _scene(tmp_path / "scene")
  summary = oracle.run(root, "walk", progress=False)
  out = root / "synth" / "walk_oracle"
  assert summary["out"] == str(out) and summary["rendered"] == sum(
      len(r) for r in poses.values())
  manifest = shards.read_manifest(out)
  assert manifest["generator"] == "posejax.synth.oracle"
  assert manifest["config"]["oracle_of"] == "walk"
  for split, rows in poses.items():
    src = shards.ShardedSplit(root / "synth" / "walk", split, verify=True)
    got = shards.ShardedSplit(out, split, verify=True)
    assert got.all_names() == src.all_names()
    np.testing.assert_array_equal(got.all_poses(), src.all_poses())
    images = np.stack([got[i]["image"] for i in range(len(got))]).astype(float)
    # Each photo is the true place seen from its own label pose: closer to a
    # direct small render at that pose than to the render at any other.
    r_wc, p = zip(*(geometry.pose_from_label(r.astype(np.float64))
                    for r in rows))
    rgb, depth = procedural.render_views("stadium", 0, "noon", shard_cam,
                                         np.stack(r_wc), np.stack(p))
    direct = np.stack([shaders.shade("plain", rgb[i], depth[i], shard_cam,
                                     r_wc[i], np.random.default_rng(0))
                       for i in range(len(rows))]).astype(float)
    diff = np.abs(images[:, None] - direct[None]).mean(axis=(2, 3, 4))
    assert np.all(np.diag(diff) < 12.0), np.diag(diff)
    off = diff + np.diag(np.full(len(rows), np.inf))
    assert np.all(np.diag(diff) < 0.6 * off.min(1)), diff
    coverage = [c for r in manifest["splits"][split]["shards"]
                for c in r["coverage"]]
    assert len(coverage) == len(rows) and min(coverage) > 0.2
  capture.close_renderer()


def test_oracle_refuses_a_scene_that_is_not_procedural(tmp_path, capsys):
  root, _, _ = _scene(tmp_path / "scene", source_kind="video")
  assert oracle.main(["--scene_dir", str(root), "--name", "walk"]) == 1
  err = capsys.readouterr().err
  assert "scene.json" in err and "not a procedural capture" in err
  assert not (root / "synth" / "walk_oracle").exists()


def test_oracle_refuses_labels_off_the_true_frame(tmp_path):
  root, _, _ = _scene(tmp_path / "scene", label_offset=0.5)
  with pytest.raises(oracle.OracleError, match="not the true frame"):
    oracle.run(root, "walk", progress=False)


def test_oracle_names_a_missing_synth_set(tmp_path):
  root, _, _ = _scene(tmp_path / "scene")
  with pytest.raises(oracle.OracleError, match="nope"):
    oracle.run(root, "nope", progress=False)


def test_oracle_resumes_its_own_shards_and_refuses_a_changed_source(tmp_path):
  root, shard_cam, poses = _scene(tmp_path / "scene")
  oracle.run(root, "walk", progress=False)
  out = root / "synth" / "walk_oracle"
  (out / "manifest.json").unlink()
  (out / "testB" / "00000.json").unlink()  # as a killed run leaves it
  again = oracle.run(root, "walk", progress=False)
  assert again["rendered"] == len(poses["testB"])  # train was kept
  assert shards.read_manifest(out)["splits"]["testB"]["count"] == len(
      poses["testB"])
  # The source synthesized anew (other poses): its old oracle is refused.
  src = root / "synth" / "walk"
  rows = poses["train"][::-1].copy()
  shards.write_shard(src, "train", 0, np.zeros((len(rows), 32, 32, 3)), rows,
                     [f"train_{i:05d}" for i in range(len(rows))])
  shards.write_manifest(src, {"train": 1, "testB": 1}, {
      "image_size": 32, "camera": shard_cam.to_dict(), "config": {"unit": 1.0},
      "variants": {s: ["plain"] * len(r) for s, r in poses.items()}})
  with pytest.raises(oracle.OracleError, match="made from another"):
    oracle.run(root, "walk", progress=False)
  capture.close_renderer()
