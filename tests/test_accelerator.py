"""scripts/accelerator_run.sh and its bundle, checked on the CPU at tiny so
that only the GPU itself is left for the device's minutes."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from posejax import shards

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import accelerator_bundle as bundle  # pylint: disable=g-import-not-at-top,wrong-import-position


def _shard_dir(root: pathlib.Path, seed: int = 0) -> pathlib.Path:
  rng = np.random.default_rng(seed)
  # Smooth images (as the resized frames are), so JPEG's error is small.
  base = rng.integers(0, 256, (5, 8, 8, 3)).astype(np.uint8)
  images = np.repeat(np.repeat(base, 8, 1), 8, 2)
  for split, n in (("train", 3), ("testA", 2)):
    lo = 0 if split == "train" else 3
    shards.write_shard(root, split, 0, images[lo:lo + n],
                       rng.normal(size=(n, shards.POSE_WIDTH)).astype(np.float32),
                       [f"{split}_{i}" for i in range(n)])
  shards.write_manifest(root, {"train": 1, "testA": 1},
                        {"image_size": 64, "source": "real frames"})
  return root


def test_real_shards_travel_as_jpeg_and_come_back_as_shards(tmp_path):
  src = _shard_dir(tmp_path / "shards")
  error = bundle.pack_shards(src, tmp_path / "carried")
  assert error["psnr_db"] > 30 and error["mean_abs_diff"] < 3
  bundle.restore_shards(tmp_path / "carried", tmp_path / "back")
  back = shards.read_manifest(tmp_path / "back")
  assert "JPEG q95" in back["source"] and back["image_size"] == 64
  for split in ("train", "testA"):
    a = shards.ShardedSplit(src, split)
    b = shards.ShardedSplit(tmp_path / "back", split, verify=True)
    assert a.all_names() == b.all_names()
    np.testing.assert_array_equal(a.all_poses(), b.all_poses())
    diff = np.abs(np.asarray(a.images[0], float) - np.asarray(b.images[0]))
    assert 0 < diff.mean() < 3


def test_pack_names_the_missing_part_of_a_scene(tmp_path):
  scene = tmp_path / "scene"
  scene.mkdir()
  (scene / "scene.json").write_text("{}")
  with pytest.raises(bundle.BundleError, match=r"split\.json: missing.*dense"):
    bundle.pack(scene, tmp_path / "b", wheels=False)
  assert not (tmp_path / "b").exists()


def test_pack_refuses_a_bundle_over_the_limit_and_leaves_none(tmp_path,
                                                              monkeypatch):
  scene = tmp_path / "scene"
  _shard_dir(scene / "shards")
  for name in ("scene.json", "split.json", "points.ply"):
    (scene / name).write_text("{}")
  for name in ("labels", "dense"):
    (scene / name).mkdir()
  info = bundle.pack(scene, tmp_path / "ok", wheels=False)
  assert info["total_mib"] < bundle.LIMIT_MIB
  assert json.loads((tmp_path / "ok" / "bundle.json").read_text()) == info
  monkeypatch.setattr(bundle, "LIMIT_MIB", 0)
  with pytest.raises(bundle.BundleError, match="over the device's 0 MiB"):
    bundle.pack(scene, tmp_path / "big", wheels=False)
  assert not list(tmp_path.glob("big*"))


def test_device_step_without_a_bundle_says_what_to_run(tmp_path):
  res = subprocess.run(
      ["bash", "scripts/accelerator_run.sh", "device", "tiny"], cwd=ROOT,
      capture_output=True, text=True,
      env={**os.environ, "BUNDLE": str(tmp_path / "none"),
           "WORK": str(tmp_path / "w")})
  assert res.returncode != 0
  assert "bundle.json: missing" in res.stderr and "pack tiny" in res.stderr


@pytest.mark.slow
def test_the_accelerator_run_passes_on_the_cpu_at_tiny(tmp_path):
  """pack, device and unpack end to end on the built-in stadium at tiny:
  real prepare, dense model, pyrender synthesis over 2 processes, training
  and evaluation of both Table-2 rows (without wheels: this venv has them)."""
  env = {**os.environ, "WORK": str(tmp_path / "work"),
         "BUNDLE": str(tmp_path / "bundle"), "OUT": str(tmp_path / "out"),
         "RESULTS_DIR": str(tmp_path / "gpu"), "NO_WHEELS": "1",
         "SYNTH_PROCS": "2", "PYTHON": sys.executable}
  run = lambda *args: subprocess.run(
      ["bash", "scripts/accelerator_run.sh", *args], cwd=ROOT, env=env,
      capture_output=True, text=True, timeout=1200)
  res = run("pack", "tiny")
  assert res.returncode == 0, res.stderr[-3000:]
  info = json.loads((tmp_path / "bundle" / "bundle.json").read_text())
  assert info["total_mib"] < bundle.LIMIT_MIB
  assert info["real_shards_jpeg"]["psnr_db"] > 30
  res = run("device", "tiny")
  assert res.returncode == 0, res.stderr[-3000:]
  stages = [json.loads(l)["stage"] for l in
            (tmp_path / "out" / "stages.jsonl").read_text().splitlines()]
  assert stages == ["restore", "synthesize",
                    "train googlepose_dagger", "evaluate googlepose_dagger",
                    "train posenet_star", "evaluate posenet_star"]
  run_info = json.loads((tmp_path / "out" / "run.json").read_text())
  assert run_info["synth_processes"] == 2 and run_info["photos"] > 0
  scene = tmp_path / "work" / "scene"
  assert "JPEG" in shards.read_manifest(scene / "shards")["source"]
  res = run("unpack", str(tmp_path / "out"))
  assert res.returncode == 0, res.stderr[-3000:]
  text = (tmp_path / "gpu" / "README.md").read_text()
  assert "| GoogLePose† |" in text and "| PoseNet* |" in text
  assert "photos/s" in text and "images/s" in text
  for key in ("googlepose_dagger", "posenet_star"):
    for split in ("testA", "testB"):
      summary = json.loads(
          (tmp_path / "gpu" / key / "eval" / f"{split}.json").read_text())
      assert np.isfinite(summary["median_position_m"])
