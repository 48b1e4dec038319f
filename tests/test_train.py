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
  # As prepare writes it: the square shard camera (camera.Pinhole fields).
  camera = {"width": size, "height": size, "fx": 1.05 * size,
            "fy": 1.05 * size, "cx": size / 2, "cy": size / 2}
  shards.write_manifest(real, counts, {"image_size": size, "seed": 1,
                                       "camera": camera})
  if synth_name:
    synth = root / "synth" / synth_name
    counts = {"train": write_split(synth, "train", n_train, size, 3),
              "testB": write_split(synth, "testB", n_test, size, 4)}
    shards.write_manifest(synth, counts, {"image_size": size, "seed": 3,
                                          "camera": camera})
  return root


def rows_last_median(work, key):
  rows = [json.loads(l) for l in (work / "metrics.jsonl").read_text().splitlines()]
  return [r for r in rows if key in r][-1][key]


def run_train(args, env_extra=None, timeout=600):
  env = dict(os.environ, XLA_FLAGS=FAST_XLA, **(env_extra or {}))
  return subprocess.run([sys.executable, "-m", "posejax.train", *args],
                        cwd=REPO, env=env, capture_output=True, text=True,
                        timeout=timeout)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
  return make_scene(tmp_path_factory.mktemp("scene"))


@pytest.mark.slow
# (position, rotation) anchors: none, and both sets at once; the second
# also resizes the 56 px crop to 40 px before the net (data.input_size).
@pytest.mark.parametrize("anchors,rotation_anchors,input_size",
                         [(0, 0, 0), (4, 3, 40)])
def test_tiny_googlepose_cli_writes_metrics_and_config(scene, tmp_path,
                                                       anchors,
                                                       rotation_anchors,
                                                       input_size):
  work = tmp_path / "run"
  t = time.time()
  r = run_train(["--config",
                 f"configs/googlepose.py:preset=tiny,scene_dir={scene}",
                 "--workdir", str(work), "--no_progress",
                 f"--config.model.anchors={anchors}",
                 f"--config.model.rotation_anchors={rotation_anchors}",
                 f"--config.data.input_size={input_size}"])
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
  # Anchors: stored with the run, their cross-entropies logged.
  stats = json.loads((work / "mean.json").read_text())
  assert len(stats.get("anchors", [])) == anchors
  assert len(stats.get("rotation_anchors", [])) == rotation_anchors
  assert ("train/loss_main_anchor" in rows[-1]) == bool(anchors)
  assert (("train/loss_main_rotation_anchor" in rows[-1])
          == bool(rotation_anchors))
  assert list((work / "tb").iterdir()), "no TensorBoard events"
  # The workdir loads back as a predictor that reproduces the logged eval.
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  predictor = inference.load(work)
  assert predictor.step == 30 and predictor.num_params > 0
  assert predictor.config.model.name == "googlenet"
  split = shards.ShardedSplit(scene / "shards", "testA")
  images = np.stack([split[i]["image"] for i in range(len(split))])
  rows = predictor(images)
  assert rows.shape == (len(split), 10)
  np.testing.assert_allclose(np.linalg.norm(rows[:, 3:7], axis=1), 1, atol=1e-6)
  pos = geometry.position_error_m(rows[:, :3], split.all_poses()[:, :3])
  assert float(np.median(pos)) == pytest.approx(
      rows_last_median(work, "testA/median_position_m"), rel=1e-4)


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


def _params(workdir, step=None):
  from posejax.training.checkpointing import Checkpointer  # pylint: disable=g-import-not-at-top
  ckpt = Checkpointer(pathlib.Path(workdir) / "checkpoints", read_only=True)
  try:
    return ckpt.restore_variables(step)
  finally:
    ckpt.close()


def _complete(workdir, step):
  # orbax renames a finished step's temporary dir to its final name.
  return (pathlib.Path(workdir) / "checkpoints" / str(step) /
          "_CHECKPOINT_METADATA").exists()


@pytest.mark.slow
def test_sigkill_and_resume_ends_bitwise_equal(scene, tmp_path):
  import jax  # pylint: disable=g-import-not-at-top
  spec = f"configs/caffepose.py:preset=tiny,scene_dir={scene}"
  extra = ["--config.total_steps=40", "--config.checkpoint_every_steps=10",
           "--config.data.photometric=0.2", "--config.model.dropout=true",
           "--no_progress"]
  ref = tmp_path / "ref"
  r = run_train(["--config", spec, "--workdir", str(ref), *extra])
  assert r.returncode == 0, r.stderr[-3000:]

  work = tmp_path / "killed"
  env = dict(os.environ, XLA_FLAGS=FAST_XLA)
  proc = subprocess.Popen([sys.executable, "-m", "posejax.train", "--config",
                           spec, "--workdir", str(work), *extra], cwd=REPO,
                          env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE)
  deadline = time.time() + 300
  while not _complete(work, 20) and time.time() < deadline:
    if proc.poll() is not None:
      pytest.fail(f"run ended before it could be killed: "
                  f"{proc.stderr.read().decode()[-2000:]}")
    time.sleep(0.05)
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  assert not _complete(work, 40), "killed too late to test anything"
  r = run_train(["--config", spec, "--workdir", str(work), *extra])
  assert r.returncode == 0, r.stderr[-3000:]
  assert "resuming" in r.stderr
  a, step_a = _params(ref)
  b, step_b = _params(work)
  assert step_a == step_b == 40
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)
  steps = [json.loads(l)["step"] for l in
           (work / "metrics.jsonl").read_text().splitlines()]
  assert steps == sorted(set(steps)), "resume duplicated metrics lines"


@pytest.mark.slow
@pytest.mark.parametrize("every", [0, 1])
def test_nan_stops_with_message_and_keeps_last_good(scene, tmp_path, every):
  """every=1: the bad step follows a checkpoint of the same good state
  (issue 17.2: orbax raised StepAlreadyExistsError over the message)."""
  work = tmp_path / "nan"
  r = run_train(["--config", f"configs/caffepose.py:preset=tiny,scene_dir={scene}",
                 "--workdir", str(work), "--config.optim.name=sgd",
                 "--config.optim.base_lr=1e12", "--config.total_steps=30",
                 f"--config.checkpoint_every_steps={every}", "--no_progress"])
  assert r.returncode == 1, r.stderr[-2000:]
  assert "non-finite" in r.stderr
  import jax  # pylint: disable=g-import-not-at-top
  variables, step = _params(work)
  assert step < 30
  assert all(np.isfinite(x).all() for x in jax.tree.leaves(variables))


def test_divergence_guard_names_the_step_and_the_growth():
  from posejax.training import trainer  # pylint: disable=g-import-not-at-top
  trainer.check_divergence(99.0, 10.0, 10.0, 50, "ckpts")  # under 10x: runs on
  trainer.check_divergence(1e9, 10.0, 0.0, 50, "ckpts")  # 0: the guard is off
  with pytest.raises(trainer.TrainError, match=r"2\.6e\+06 at step 50 is over "
                     r"10x its first logged value 8500.*diverging"):
    trainer.check_divergence(2.6e6, 8500.0, 10.0, 50, "ckpts")


def test_first_logged_loss_survives_a_resume_and_a_torn_line(tmp_path):
  from posejax.training import logger  # pylint: disable=g-import-not-at-top
  path = tmp_path / "metrics.jsonl"
  path.write_text('{"step": 25, "train/loss": 4.5}\n'
                  '{"step": 50, "train/loss": 3.0}\n{"step": 75, "tra')
  assert logger.first_logged_loss(path, 50) == 4.5
  assert logger.first_logged_loss(path, 0) is None  # a fresh start


def test_a_torn_metrics_line_does_not_stop_a_resume(tmp_path, capsys):
  """A line cut short by a full disk (issue 17.6): the resume keeps the
  rows up to its checkpoint, drops the torn one and says so."""
  from posejax.training import logger  # pylint: disable=g-import-not-at-top
  path = tmp_path / "metrics.jsonl"
  path.write_text('{"step": 25, "train/loss": 4.5}\n'
                  '{"step": 50, "train/loss": 3.0}\n{"step": 75, "tra')
  log = logger.MetricsLog(tmp_path, 50, True)
  log.close()
  assert [json.loads(l)["step"] for l in path.read_text().splitlines()] == \
      [25, 50]
  assert "dropped 1 unreadable line" in capsys.readouterr().err
  # A complete line that no longer parses was not cut short: it is named,
  # not deleted.
  path.write_text('{"step": 25, "train/loss": 4.5}\n{"step": 5@, "tra"}\n'
                  '{"step": 75, "train/loss": 2.0}\n')
  with pytest.raises(logger.MetricsError, match=r"metrics.jsonl:2: not a "):
    logger.MetricsLog(tmp_path, 50, True)
  assert "5@" in path.read_text()


def test_a_wrong_scene_dir_writes_nothing_and_names_the_folder(tmp_path):
  """A failed start must not poison the workdir (issue 17.4): no
  config.json, so the corrected rerun is not refused."""
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  from posejax.training import input_pipeline, trainer  # pylint: disable=g-import-not-at-top
  missing = tmp_path / "no_such_scene"
  config = configlib.load(
      str(REPO / f"configs/googlepose.py:preset=tiny,scene_dir={missing}"))
  work = tmp_path / "work"
  with pytest.raises(input_pipeline.DataError,
                     match=f"{missing}: no such directory.*posejax.prepare"):
    trainer.train(config, work, progress=False)
  assert not (work / "config.json").exists()


@pytest.mark.slow
def test_a_diverging_run_stops_with_a_clear_message(scene, tmp_path):
  work = tmp_path / "diverge"
  # A ratio under 1 makes every logged loss after the first count as growth,
  # so the loop's guard fires at the second log (step 10) whatever the data.
  r = run_train(["--config", f"configs/googlepose.py:preset=tiny,scene_dir={scene}",
                 "--workdir", str(work), "--config.max_loss_ratio=1e-9",
                 "--no_progress"])
  assert r.returncode == 1, r.stderr[-2000:]
  assert "diverging" in r.stderr and "at step 10" in r.stderr
  rows = [json.loads(l) for l in (work / "metrics.jsonl").read_text().splitlines()]
  assert [row["step"] for row in rows if "train/loss" in row] == [5, 10]


def _state_and_step(config, mesh_devices, stats=None):
  import jax  # pylint: disable=g-import-not-at-top
  from posejax import models  # pylint: disable=g-import-not-at-top
  from posejax.models import backends  # pylint: disable=g-import-not-at-top
  from posejax.training import losses, optim  # pylint: disable=g-import-not-at-top
  from posejax.training import step as step_lib  # pylint: disable=g-import-not-at-top
  if stats is None:  # no label statistics: raw outputs, raw residuals
    config.unlock()
    config.model.normalize_targets = False
    config.model.anchors = config.model.rotation_anchors = 0
    config.loss.units = "raw"
    config.lock()
  kind = losses.target_kind(config.loss)
  backend = backends.for_platform()
  model = models.build(config.model, kind, backend.ops)
  state, tx, sched = step_lib.init_state(
      config, model, backend,
      lambda p: optim.make(config.optim, p, 1, config.total_steps))
  mesh = jax.make_mesh((len(mesh_devices),), ("data",), devices=mesh_devices,
                       axis_types=(jax.sharding.AxisType.Auto,))
  step, repl, data = step_lib.compile_step(config, kind, model, backend, tx,
                                           sched, mesh, stats)
  return jax.device_put(state, repl), step, data


def _batch(n, crop, seed=0):
  rng = np.random.default_rng(seed)
  rows = random_rows(n, rng)
  return {"image": rng.normal(0, 50, (n, crop, crop, 3)).astype(np.float32),
          "pose": rows.astype(np.float32)}


def test_micro_batches_give_the_full_batch_update():
  import jax  # pylint: disable=g-import-not-at-top
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  out = {}
  for k in (1, 4):
    config = configlib.load("configs/caffepose.py:preset=tiny",
                            [("accum_steps", str(k)), ("optim.name", "sgd"),
                             ("optim.base_lr", "1e-4"), ("batch_size", "8")])
    state, step, _ = _state_and_step(config, jax.devices()[:1])
    batch = _batch(8, config.data.crop)
    rng = jax.random.key_data(jax.random.key(0))
    state, metrics = step(state, batch, rng)
    state, metrics = step(state, batch, rng)  # momentum carries over too
    out[k] = (jax.device_get(state.params), float(metrics["train/loss"]))
  (p1, l1), (p4, l4) = out[1], out[4]
  assert l1 == pytest.approx(l4, rel=1e-5)
  s0, _, _ = _state_and_step(config, jax.devices()[:1])
  p0 = jax.device_get(s0.params)
  for a, b, c in zip(jax.tree.leaves(p1), jax.tree.leaves(p4),
                     jax.tree.leaves(p0)):
    d1, d4 = a - c, b - c  # the two steps' total update per tensor
    scale = float(np.abs(d1).max())
    assert scale > 0, "a tensor did not move: the test would prove nothing"
    # fp32 sums in another order: equal to ~1e-4 of the update's size.
    assert float(np.abs(d1 - d4).max()) <= 1e-3 * scale + 1e-8


_TWO_DEVICES = r"""
import json, sys, jax, numpy as np
sys.path.insert(0, "tests")
import test_train as t
from posejax import configlib
# The published layout: at init on noise images the GroupNorm one's first
# gradient is chaotic (its input scaled by 1 + 1e-6 moved the gradient norm
# by 0.8%, measured), so fp32 sums in another order differ by more than
# this test's tolerance; what is tested, the split over devices, is the same.
config = configlib.load("configs/googlepose.py:preset=tiny",
                        [("optim.name", "sgd"), ("optim.base_lr", "1e-5"),
                         ("model.norm", "none")])
batch = t._batch(8, config.data.crop)
rng = jax.random.key_data(jax.random.key(0))
out = {}
for n in (1, 2):
  state, step, data = t._state_and_step(config, jax.devices()[:n])
  sharded = {k: jax.device_put(v, data) for k, v in batch.items()}
  state, m = step(state, sharded, rng)
  leaves = jax.tree.leaves(jax.device_get(state.params))
  out[n] = {"loss": float(m["train/loss"]), "ndev": len(sharded["image"].sharding.device_set),
            "p": [float(np.asarray(x).ravel()[0]) for x in leaves[:20]]}
print(json.dumps(out))
"""


@pytest.mark.slow
def test_two_host_devices_give_the_same_loss_as_one():
  env = dict(os.environ,
             XLA_FLAGS=f"{FAST_XLA} --xla_force_host_platform_device_count=2")
  r = subprocess.run([sys.executable, "-c", _TWO_DEVICES], cwd=REPO, env=env,
                     capture_output=True, text=True, timeout=600)
  assert r.returncode == 0, r.stderr[-3000:]
  out = json.loads(r.stdout.strip().splitlines()[-1])
  assert out["2"]["ndev"] == 2 and out["1"]["ndev"] == 1
  assert out["2"]["loss"] == pytest.approx(out["1"]["loss"], rel=1e-5)
  np.testing.assert_allclose(out["2"]["p"], out["1"]["p"], rtol=1e-4, atol=1e-7)


def test_global_norm_matches_optax():
  """step.global_norm is optax's norm, with either backend's sums (XLA:CPU's
  folded ones, for its speed, and the plain ones)."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import optax  # pylint: disable=g-import-not-at-top
  from posejax.models import backends  # pylint: disable=g-import-not-at-top
  from posejax.training import step  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  tree = {"a": jnp.asarray(rng.normal(size=(33, 65)), jnp.float32),
          "b": [jnp.asarray(rng.normal(size=(7,)), jnp.float32),
                jnp.asarray(rng.normal(size=(2, 3, 32, 4)), jnp.float32)],
          "c": jnp.asarray(3.0, jnp.float32)}
  for backend in (backends.XLA_CPU, backends.PLAIN):
    np.testing.assert_allclose(float(step.global_norm(tree, backend.sum_rows)),
                               float(optax.tree.norm(tree)), rtol=1e-6)


def test_update_if_steps_or_keeps_the_state_in_place():
  """step.update_if gives tx's step where good and the old state bit for
  bit where not, in both its forms; as the conditional (CPU's), jitted with
  the state donated, XLA copies no parameter or momentum buffer (as wheres
  it copied both: the copy check fails on that form)."""
  import re  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import optax  # pylint: disable=g-import-not-at-top
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  from posejax.training import optim, step as step_lib  # pylint: disable=g-import-not-at-top
  # The paper preset: SGD + momentum, weight decay on kernels, and a 10x
  # rate on fc_new, so every optax group is in the update.
  optim_config = configlib.load("configs/caffepose.py:preset=paper", []).optim
  rng = np.random.default_rng(0)
  params = {"fc6": {"kernel": rng.normal(size=(384, 256)), "bias": rng.normal(size=256)},
            "fc_new": {"kernel": rng.normal(size=(256, 64))}}
  params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)
  grads = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape),
                                             jnp.float32), params)
  tx, _ = optim.make(optim_config, params, 10)
  opt_state = tx.init(params)
  # one eager step first, so the momentum is not zero
  updates, opt_state = tx.update(grads, opt_state, params)
  params = optax.apply_updates(params, updates)
  updates, want_opt = tx.update(grads, opt_state, params)
  want = (optax.apply_updates(params, updates), want_opt)
  host = lambda tree: jax.tree.map(np.asarray, jax.device_get(tree))
  # host copies of copies: a host view of a buffer would keep jax from
  # donating it
  before = host(jax.tree.map(jnp.copy, (params, opt_state)))
  for conditional in (True, False):  # CPU's form, and other backends' wheres
    step = jax.jit(lambda good, p, o, g, c=conditional: step_lib.update_if(
        good, tx, g, p, o, conditional=c), donate_argnums=(1, 2))
    if conditional:
      hlo = step.lower(True, params, opt_state, grads).compile().as_text()
      copied = [line for line in hlo.splitlines() if " copy(" in line and
                re.search(r"f32\[(384,256|256,64|256)\]", line)]
      assert not copied, copied
    kept = step(False, *jax.tree.map(jnp.copy, (params, opt_state)), grads)
    for a, b in zip(jax.tree.leaves(host(kept)), jax.tree.leaves(before)):
      np.testing.assert_array_equal(a, b)
    state = jax.tree.map(jnp.copy, (params, opt_state))
    donated = jax.tree.leaves(state)
    got = step(True, *state, grads)
    assert all(x.is_deleted() for x in donated), "the state was not donated"
    for a, b in zip(jax.tree.leaves(host(got)), jax.tree.leaves(host(want))):
      np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    moved = jax.tree.leaves(host(got)[0])
    assert all(np.abs(a - b).max() > 0 for a, b in
               zip(moved, jax.tree.leaves(before[0]))), "a tensor did not move"


def test_config_xla_flags_reach_xla_before_jax_starts(monkeypatch):
  """train.add_xla_flags appends once (XLA accepts it when jax starts) and
  refuses once jax has started, when XLA would silently ignore it, unless
  the flags are already set (a second config in the same process)."""
  flag = "--xla_cpu_experimental_ynn_fusion_type=dot"
  code = ("import os, jax; from posejax import train\n"
          f"train.add_xla_flags({flag!r}); train.add_xla_flags({flag!r})\n"
          "print(os.environ['XLA_FLAGS'])\n"
          "print(float(jax.numpy.ones(2).sum()))")
  env = dict(os.environ, XLA_FLAGS="--xla_cpu_use_onednn=false")
  out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                       capture_output=True, text=True).stdout.split("\n")
  assert out[0] == f"--xla_cpu_use_onednn=false {flag}"
  assert out[1] == "2.0"
  import jax  # pylint: disable=g-import-not-at-top
  from posejax import train  # pylint: disable=g-import-not-at-top
  jax.numpy.ones(1).block_until_ready()
  monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_onednn=false")
  with pytest.raises(train.TrainError, match="already started"):
    train.add_xla_flags(flag)
  monkeypatch.setenv("XLA_FLAGS", f"--xla_cpu_use_onednn=false {flag}")
  train.add_xla_flags(flag)  # already there: nothing to do, no error
  assert os.environ["XLA_FLAGS"] == f"--xla_cpu_use_onednn=false {flag}"
