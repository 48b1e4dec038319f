"""python -m posejax.synthesize on a tiny room scene, with real EGL rendering."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
from PIL import Image

from posejax import geometry, shards, synthesize
from posejax.camera import Pinhole
from posejax.scene import labels
from posejax.synth import photos, scenes, shaders
from test_dense import room_with_dense  # pylint: disable=g-bad-import-order


@pytest.fixture(scope="module")
def room(tmp_path_factory):
  return room_with_dense(tmp_path_factory)


@pytest.fixture(scope="module")
def tiny_run(room):
  return photos.run(room, "tiny", progress=False)


def test_tiny_run_writes_train_and_testb_shards_the_loader_reads(room,
                                                                 tiny_run):
  out = room / "synth" / "tiny"
  assert tiny_run["manifest"] and tiny_run["shards_left"] == 0
  cam = json.loads((room / "scene.json").read_text())["shard_camera"]
  for split in ("train", "testB"):
    ds = shards.ShardedSplit(out, split, verify=True)
    assert ds.image_shape == (cam["height"], cam["width"], 3)
    assert len(set(ds.all_names())) == len(ds)
    poses = ds.all_poses()
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:7], axis=1), 1,
                               atol=1e-5)
    images = np.stack([ds[i]["image"] for i in range(len(ds))])
    assert images.reshape(len(ds), -1).std(1).min() > 1.0  # no blank photo
  manifest = shards.read_manifest(out)
  assert manifest["camera"] == cam
  assert manifest["splits"]["train"]["count"] == 48
  assert set(manifest["variants"]["train"]) == set(
      photos.DEFAULT_VARIANTS)


def test_rerun_skips_complete_shards_and_redoes_a_missing_one(room, tiny_run):
  out = room / "synth" / "tiny"
  again = photos.run(room, "tiny", progress=False)
  assert again["rendered"] == 0 and again["skipped_shards"] == 3
  before = np.load(out / "train" / "00001.images.npy")
  # A killed writer leaves the shard without its JSON: it is not complete.
  (out / "train" / "00001.json").unlink()
  (out / "manifest.json").unlink()
  with pytest.raises(shards.ShardError):
    shards.ShardedSplit(out, "train")
  redo = photos.run(room, "tiny", progress=False)
  assert redo["skipped_shards"] == 2 and redo["rendered"] == 16
  np.testing.assert_array_equal(np.load(out / "train" / "00001.images.npy"),
                                before)  # deterministic per photo


def test_split_over_processes_writes_the_manifest_when_all_are_done(room):
  first = photos.run(room, "tiny", name="split", num_shards=2, shard=0,
                     progress=False)
  assert not first["manifest"] and first["shards_left"] == 1
  assert not (room / "synth" / "split" / "manifest.json").exists()
  second = photos.run(room, "tiny", name="split", num_shards=2, shard=1,
                      progress=False)
  assert second["manifest"]
  a = shards.ShardedSplit(room / "synth" / "split", "train")
  b = shards.ShardedSplit(room / "synth" / "tiny", "train")
  np.testing.assert_array_equal(a.all_poses(), b.all_poses())


def test_shard_processes_at_once_and_the_same_shard_twice(room, tiny_run):
  """Issue 17.8: `--shard 0/2` and `1/2` at the same time, plus a second
  copy of 1/2, over one scene: each process writes under names of its own,
  so the manifest ends complete and every shard byte-equal to the
  one-process run's."""
  import subprocess, sys  # pylint: disable=g-import-not-at-top,g-multiple-import
  cmd = [sys.executable, "-m", "posejax.synthesize", "--scene_dir",
         str(room), "--preset", "tiny", "--name", "race", "--num_shards", "2"]
  procs = [subprocess.Popen(cmd + ["--shard", k], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
           for k in ("0", "1", "1")]
  for proc in procs:
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-2000:]
  race, one = room / "synth" / "race", room / "synth" / "tiny"
  m_race, m_one = shards.read_manifest(race), shards.read_manifest(one)
  for split in ("train", "testB"):
    assert [r["sha256"] for r in m_race["splits"][split]["shards"]] == \
        [r["sha256"] for r in m_one["splits"][split]["shards"]]
    shards.ShardedSplit(race, split, verify=True)
  assert not [p for p in race.rglob("*") if ".tmp" in p.name]
  # The whole manifest is the 1-process one, but for the folder's name.
  unnamed = lambda m: {**m, "config": {  # pylint: disable=g-long-lambda
      k: v for k, v in m["config"].items() if k != "name"}}
  assert unnamed(m_race) == unnamed(m_one)

def test_changed_config_is_refused_not_mixed(room, tiny_run):
  with pytest.raises(scenes.SynthError, match="another config"):
    photos.run(room, "tiny", variants=["plain"], progress=False)


def test_render_poses_refuses_names_that_leave_out(room, tmp_path, capsys):
  """A labels row named ../x must not write outside --out (issue 17.7)."""
  names, rows = labels.read(room / "labels" / "train.csv")
  bad = tmp_path / "bad.csv"
  labels.write(bad, ["../escaped"] + names[1:2], rows[:2])
  out = tmp_path / "renders"
  rc = synthesize.main(["--scene_dir", str(room), "--preset", "tiny",
                        "--render_poses", str(bad), "--out", str(out)])
  assert rc == 1
  err = capsys.readouterr().err
  assert "bad.csv" in err and "'../escaped'" in err, err
  assert not (tmp_path / "escaped.png").exists() and not out.exists()

def test_render_poses_lines_up_with_the_real_frames(room, tmp_path):
  out = tmp_path / "renders"
  rc = synthesize.main(["--scene_dir", str(room), "--preset", "tiny",
                        "--render_poses", "labels/train.csv", "--out",
                        str(out), "--variant", "none"])
  assert rc == 0
  from PIL import Image  # pylint: disable=g-import-not-at-top
  real = shards.ShardedSplit(room / "shards", "train")
  summary = json.loads((out / "render_poses.json").read_text())
  assert summary["mean_coverage"] > 0.85
  errs = []
  for i in range(len(real)):
    item = real[i]
    img = np.asarray(Image.open(out / f"{item['name']}.png"))
    assert img.shape == item["image"].shape
    drawn = img.sum(-1) > 0
    errs.append(np.abs(img.astype(float) - item["image"])[drawn].mean())
  # Misaligned by even a few pixels, this noise texture would differ by ~40.
  assert np.median(errs) < 15


def test_bad_scene_dir_exits_nonzero_naming_the_file(tmp_path, capsys):
  rc = synthesize.main(["--scene_dir", str(tmp_path)])
  assert rc == 1
  err = capsys.readouterr().err
  assert err.startswith("error: ") and "scene.json" in err


def test_unknown_variant_is_refused(room):
  with pytest.raises(shaders.ShaderError, match="sepia"):
    photos.run(room, "tiny", name="bad", variants=["sepia"],
               progress=False)


def test_shaders_fill_sky_only_where_nothing_was_drawn():
  cam = Pinhole(32, 24, 20.0, 20.0, 16.0, 12.0)
  rng = np.random.default_rng(0)
  rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
  depth = np.full((24, 32), 5.0, np.float32)
  depth[:8] = 0  # the top third is empty
  r_wc = geometry.matrix_from_euler(np.array([0.0, 0.0, 0.0]))
  plain = shaders.shade("plain", rgb, depth, cam, r_wc, rng)
  np.testing.assert_array_equal(plain[8:], rgb[8:])
  sky = plain[:8].reshape(-1, 3).astype(float)
  assert sky[:, 2].mean() > sky[:, 0].mean()  # a clear sky is blue
  dusk = shaders.shade("dusk", rgb, depth, cam, r_wc, rng)
  assert not np.array_equal(dusk, plain)
  j1 = shaders.shade("jitter", rgb, depth, cam, r_wc,
                     np.random.default_rng(5))
  j2 = shaders.shade("jitter", rgb, depth, cam, r_wc,
                     np.random.default_rng(5))
  np.testing.assert_array_equal(j1, j2)


@pytest.mark.slow
def test_fidelity_cli_writes_metrics_and_figures(room, tmp_path):
  from posejax.synth import fidelity  # pylint: disable=g-import-not-at-top
  shutil.copy(room / "scene.json", tmp_path / "scene.json")
  rc = fidelity.main(["--scene_dir", str(room), "--preset", "tiny", "--out",
                      str(tmp_path / "fid")])
  assert rc == 0
  summary = json.loads((tmp_path / "fid" / "fidelity.json").read_text())
  assert summary["models"]["dense"]["mean_coverage"] > 0.85
  assert summary["models"]["sparse"]["mean_coverage"] < 0.5
  assert (tmp_path / "fid" / "variants.png").stat().st_size > 1000


def test_coverage_is_recorded_and_matches_a_fresh_render(room, tiny_run):
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  out = room / "synth" / "tiny"
  got = coverage.measure(out, progress=False)
  assert got["train"]["source"] == "recorded"
  manifest = shards.read_manifest(out)
  cov = coverage.recorded(manifest, "train")
  holes = coverage.recorded(manifest, "train", "holes")
  assert len(cov) == 48 and ((0 <= cov) & (cov <= 1)).all()
  assert len(holes) == 48 and (holes <= 1 - cov + 1e-4).all()
  assert "holes" in got["train"] and "holes median" in coverage.format_line(
      "train", got["train"])
  from posejax.eval import figures  # pylint: disable=g-import-not-at-top
  assert figures.main(["coverage", str(out), "--out",
                       str(room / "map.png")]) == 0
  assert Image.open(room / "map.png").format == "PNG"
  # A synth dir made before coverage was recorded: rendered again instead.
  for record in manifest["splits"]["train"]["shards"]:
    del record["coverage"]
  again = room / "synth" / "tiny_unrecorded"
  shutil.copytree(out, again)
  shards.write_json_atomic(again / "manifest.json", manifest)
  fresh, fresh_holes = coverage.rendered(again, "train", progress=False)
  np.testing.assert_allclose(fresh, cov, atol=1e-3)
  np.testing.assert_allclose(fresh_holes, holes, atol=1e-3)


def test_enclosed_holes_count_background_inside_the_model_not_sky():
  depth = np.ones((20, 30), np.float32)
  depth[:4] = 0.0  # sky above a roof line: reaches the border
  depth[10:14, 10:15] = 0.0  # a hole in the wall: 20 px of 600
  assert photos.coverage(depth) == pytest.approx(1 - 140 / 600)
  assert photos.enclosed_holes(depth) == pytest.approx(20 / 600)
  assert photos.enclosed_holes(np.ones((5, 5))) == 0.0


def test_photos_under_the_coverage_bar_are_redrawn(room, monkeypatch):
  from posejax.synth import sampler  # pylint: disable=g-import-not-at-top
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  plain = photos.run(room, "tiny", name="cov_plain", variants=["plain"],
                     progress=False)
  assert plain["manifest"]
  # An unreachable bar: every photo is re-drawn, and the best try is kept.
  monkeypatch.setitem(sampler.PRESETS, "tiny", dataclasses.replace(
      sampler.PRESETS["tiny"], min_coverage=1.01, redraws=3))
  photos.run(room, "tiny", name="cov_redrawn", variants=["plain"],
             progress=False)
  base = shards.read_manifest(room / "synth" / "cov_plain")
  redo = shards.read_manifest(room / "synth" / "cov_redrawn")
  first = coverage.recorded(base, "train")
  best = coverage.recorded(redo, "train")
  assert (best >= first - 1e-6).all()
  tries = np.concatenate([r["redraws"] for r in
                          redo["splits"]["train"]["shards"]])
  assert tries.max() > 0  # some photo was replaced by a re-draw
  # A re-drawn photo keeps its position; its label is its new orientation.
  a = shards.ShardedSplit(room / "synth" / "cov_plain", "train").all_poses()
  b = shards.ShardedSplit(room / "synth" / "cov_redrawn", "train").all_poses()
  np.testing.assert_allclose(a[:, :3], b[:, :3], atol=1e-5)
  moved = tries > 0
  assert (np.abs(a[moved, 3:7] - b[moved, 3:7]).max(1) > 1e-4).all()


def test_coverage_cli_rejects_a_non_synth_dir(tmp_path, capsys):
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  assert coverage.main([str(tmp_path)]) == 2
  assert "manifest.json" in capsys.readouterr().err


def test_first_run_measures_fidelity_and_passes_a_faithful_model(room,
                                                                 tiny_run):
  """synthesize gates on fidelity: the room's model, rendered at its
  testA poses and left-one-out at train poses, is above the floor."""
  from posejax.synth import fidelity  # pylint: disable=g-import-not-at-top
  gate = tiny_run["fidelity"]
  assert gate == json.loads((room / "fidelity" / "gate.json").read_text())
  for split in ("testA", "train"):
    m = gate["splits"][split]
    assert m["gradient_ncc"] >= fidelity.FLOOR["gradient_ncc"], m
    assert m["psnr_filled_db"] > 17.0, m
    assert (room / "fidelity" / f"gate_{split}.png").exists()
  assert gate["splits"]["train"]["leave_one_out"]
  assert gate["below_floor"] == [] and fidelity.warning_lines(gate) == []


def test_a_model_that_does_not_look_like_the_place_is_flagged_loudly(
    tmp_path, room, capsys):
  """Textures swapped for grey noise: coverage stays, the look does not;
  synthesize still writes the photos but says so, and the report line
  names the failed split."""
  from PIL import Image  # pylint: disable=g-import-not-at-top
  from posejax.synth import fidelity  # pylint: disable=g-import-not-at-top
  bad = tmp_path / "room"
  shutil.copytree(room, bad, ignore=shutil.ignore_patterns(
      "synth", "fidelity", "dense.lock"))
  rng = np.random.default_rng(0)
  for tex in (bad / "dense" / "textures").glob("*.jpg"):
    w, h = Image.open(tex).size
    Image.fromarray(rng.integers(0, 255, (h, w), np.uint8)).convert(
        "RGB").save(tex)
  rc = synthesize.main(["--scene_dir", str(bad), "--preset", "tiny"])
  err = capsys.readouterr().err
  assert rc == 0 and "do not look like the place" in err
  assert "testA: gradient_ncc" in err
  lines = fidelity.report_lines(bad)
  assert lines[0].startswith("**The synthesized photos do not look like")
