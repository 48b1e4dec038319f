"""Training across processes as across hosts: 2 local processes under
jax.distributed (coordinator on localhost, CPU collectives through gloo),
each feeding its half of the global batch, give the 1-process run's losses
and params, and either run's checkpoint resumes in the other.

The 1-process reference runs on 2 host devices, the same devices and
partitioning as the 2 processes' one each: what is tested is the
processes' plumbing (their parts of each batch, the collectives, the
checkpoints), which must add nothing. Against 1 device the partitioned
reductions round differently, and Adam's first steps (about lr * sign(g))
amplify that: 5e-5 relative in the loss at step 2, 1.4% at step 6 on this
tiny run; test_train checks 1 and 2 devices over one step.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import test_train as tt  # pylint: disable=wrong-import-position

STEPS, MIDDLE = 6, 3
# Dropout and photometric jitter on, so the per-row randomness must follow
# the rows across processes too.
EXTRA = [f"--config.total_steps={STEPS}",
         f"--config.checkpoint_every_steps={MIDDLE}",
         "--config.log_every_steps=1", "--config.eval_every_steps=0",
         "--config.data.photometric=0.2", "--config.data.real_fraction=0.5",
         "--no_progress"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
  return tt.make_scene(tmp_path_factory.mktemp("scene"))


def _spec(scene):
  return f"configs/googlepose.py:preset=tiny,scene_dir={scene}"


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def _train(scene, workdir, processes: int):
  """Runs the train CLI in `processes` processes; fails the test on error."""
  base = [sys.executable, "-m", "posejax.train", "--config", _spec(scene),
          "--workdir", str(workdir), *EXTRA]
  env = dict(os.environ, XLA_FLAGS=tt.FAST_XLA)
  if processes == 1:
    env["XLA_FLAGS"] += " --xla_force_host_platform_device_count=2"
    r = subprocess.run(base, cwd=tt.REPO, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return
  address = f"localhost:{_free_port()}"
  procs = [subprocess.Popen(
      [*base, "--distributed", "--coordinator_address", address,
       "--num_processes", str(processes), "--process_id", str(i)],
      cwd=tt.REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
      text=True) for i in range(processes)]
  try:
    outs = [p.communicate(timeout=600) for p in procs]
  finally:
    for p in procs:
      p.kill()
  for i, (p, (_, err)) in enumerate(zip(procs, outs)):
    assert p.returncode == 0, f"process {i}: {err[-3000:]}"


def _losses(workdir):
  rows = [json.loads(l) for l in
          (workdir / "metrics.jsonl").read_text().splitlines()]
  return {r["step"]: r["train/loss"] for r in rows if "train/loss" in r}


def _assert_same_run(a, b):
  import jax  # pylint: disable=g-import-not-at-top
  la, lb = _losses(a), _losses(b)
  assert sorted(la) == sorted(lb) == list(range(1, STEPS + 1))
  for step in la:
    assert lb[step] == pytest.approx(la[step], rel=1e-5), step
  pa, step_a = tt._params(a)  # pylint: disable=protected-access
  pb, step_b = tt._params(b)  # pylint: disable=protected-access
  assert step_a == step_b == STEPS
  for x, y in zip(jax.tree.leaves(pa), jax.tree.leaves(pb)):
    scale = max(float(np.max(np.abs(x))), 1e-6)
    np.testing.assert_allclose(y, x, rtol=1e-5, atol=1e-5 * scale)


def _back_to_middle(src, dst):
  """A copy of workdir src as it was at step MIDDLE: later checkpoints gone
  (its metrics lines after MIDDLE are dropped by the resume itself)."""
  shutil.copytree(src, dst)
  for step_dir in (dst / "checkpoints").iterdir():
    if step_dir.name.isdigit() and int(step_dir.name) > MIDDLE:
      shutil.rmtree(step_dir)


@pytest.mark.slow
def test_two_processes_train_as_one_and_resume_across(scene, tmp_path):
  one, two = tmp_path / "one", tmp_path / "two"
  _train(scene, one, 1)
  _train(scene, two, 2)
  _assert_same_run(one, two)
  assert (two / "config.json").exists() and (two / "mean.json").exists()
  # This test's own process has one device: a 2-process checkpoint reads
  # there as well (inference, predict).
  import jax  # pylint: disable=g-import-not-at-top
  for x, y in zip(jax.tree.leaves(tt._params(one, MIDDLE)[0]),  # pylint: disable=protected-access
                  jax.tree.leaves(tt._params(two, MIDDLE)[0])):  # pylint: disable=protected-access
    np.testing.assert_array_equal(x, y)

  # 2 processes' step-3 checkpoint finished by 1 process, and back.
  for src, dst, processes in ((two, tmp_path / "two_then_one", 1),
                              (one, tmp_path / "one_then_two", 2)):
    _back_to_middle(src, dst)
    _train(scene, dst, processes)
    _assert_same_run(one, dst)
