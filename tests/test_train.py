"""The train CLI and loop: it runs, resumes bit for bit, stops on NaN, and
its update is the same however the batch is split (micro-batches, devices)."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from posejax import geometry, shards

REPO = pathlib.Path(__file__).resolve().parents[1]
# Compiling is most of a tiny run's time on a 2-core CPU; LLVM's -O0 halves
# it here and runs these small steps about as fast.
FAST_XLA = "--xla_backend_optimization_level=0"


def random_rows(n: int, rng: np.random.Generator) -> np.ndarray:
  """Label rows with positions in a 4 m box and yaw all the way round."""
  p = rng.uniform(-2.0, 2.0, (n, 3))
  pyr = np.stack([rng.uniform(-20, 20, n), rng.uniform(-180, 180, n),
                  rng.uniform(-10, 10, n)], -1)
  return geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)


def pose_images(rows: np.ndarray, size: int, rng) -> np.ndarray:
  """Images that depend on the pose (stripes whose phase/frequency follow
  it) plus noise, so a model can learn the mapping, not only memorize."""
  yy, xx = np.mgrid[0:size, 0:size] / size
  out = []
  for r in rows:
    x, y, z, pitch, yaw, roll = geometry.pose6_from_label(r)
    a = np.deg2rad(yaw)
    chans = [np.sin(2 * np.pi * (np.cos(a) * xx + np.sin(a) * yy) * (2 + x)),
             np.sin(2 * np.pi * (yy * (2 + y) + pitch / 40)),
             np.sin(2 * np.pi * (xx * (2 + z) + roll / 20))]
    img = 128 + 90 * np.stack(chans, -1) + rng.normal(0, 8, (size, size, 3))
    out.append(np.clip(img, 0, 255).astype(np.uint8))
  return np.stack(out)


def write_split(root, split, n, size, seed, shard_size=16):
  rng = np.random.default_rng(seed)
  rows = random_rows(n, rng)
  images = pose_images(rows, size, rng)
  count = 0
  for index, start in enumerate(range(0, n, shard_size)):
    sl = slice(start, start + shard_size)
    shards.write_shard(root, split, index, images[sl], rows[sl],
                       [f"frame_{i:06d}" for i in range(start, min(n, start + shard_size))])
    count += 1
  return count


def make_scene(root: pathlib.Path, n_train=32, n_test=16, size=64,
               synth_name="tiny") -> pathlib.Path:
  """A scene dir with real shards (train, testA) and synth/<name> (train, testB)."""
  real = root / "shards"
  counts = {"train": write_split(real, "train", n_train, size, 1),
            "testA": write_split(real, "testA", n_test, size, 2)}
  shards.write_manifest(real, counts, {"image_size": size, "seed": 1})
  if synth_name:
    synth = root / "synth" / synth_name
    counts = {"train": write_split(synth, "train", n_train, size, 3),
              "testB": write_split(synth, "testB", n_test, size, 4)}
    shards.write_manifest(synth, counts, {"image_size": size, "seed": 3})
  return root


def run_train(args, env_extra=None, timeout=600):
  env = dict(os.environ, XLA_FLAGS=FAST_XLA, **(env_extra or {}))
  return subprocess.run([sys.executable, "-m", "posejax.train", *args],
                        cwd=REPO, env=env, capture_output=True, text=True,
                        timeout=timeout)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
  return make_scene(tmp_path_factory.mktemp("scene"))


def test_tiny_googlepose_cli_writes_metrics_and_config(scene, tmp_path):
  work = tmp_path / "run"
  t = time.time()
  r = run_train(["--config",
                 f"configs/googlepose.py:preset=tiny,scene_dir={scene}",
                 "--workdir", str(work), "--no_progress"])
  elapsed = time.time() - t
  assert r.returncode == 0, r.stderr[-3000:]
  assert elapsed < 120, f"tiny run took {elapsed:.0f} s"
  config = json.loads((work / "config.json").read_text())
  assert config["model"]["name"] == "googlenet"
  rows = [json.loads(l) for l in (work / "metrics.jsonl").read_text().splitlines()]
  assert rows[-1]["step"] == 30
  for key in ("train/loss", "train/images_per_s", "testA/median_position_m",
              "testB/median_rotation_deg"):
    assert key in rows[-1], sorted(rows[-1])
  assert all(np.isfinite(v) for r in rows for v in r.values())
  assert list((work / "tb").iterdir()), "no TensorBoard events"


def test_misspelt_override_fails_with_suggestion(scene, tmp_path):
  r = run_train(["--config", f"configs/googlepose.py:preset=tiny,scene_dir={scene}",
                 "--workdir", str(tmp_path / "w"), "--config.optim.base_rl=0.1"])
  assert r.returncode != 0
  assert "error:" in r.stderr and "base_lr" in r.stderr, r.stderr
  assert not (tmp_path / "w" / "config.json").exists()


def test_missing_synth_dir_is_a_clear_error(scene, tmp_path):
  r = run_train(["--config", f"configs/googlepose.py:preset=tiny,scene_dir={scene},"
                 "synth_name=nosuch", "--workdir", str(tmp_path / "w")])
  assert r.returncode != 0
  assert "error:" in r.stderr and "nosuch" in r.stderr, r.stderr
