"""Evaluation and prediction: summaries, per-frame files, export formats.

Most tests drive evaluate/predict with a stand-in predictor that reads the
frame index written into each image and answers the true pose moved by a
known amount, so every number in the outputs is known in advance. The
slow test at the end trains a real tiny model with posejax.train.
"""

import json
import shutil
import subprocess
import sys

import ml_collections
import numpy as np
import pytest
from PIL import Image

from posejax import evaluate
from posejax import geometry
from posejax import poses, predict
from posejax import shards
from posejax.eval import evaluation
from posejax.eval import metrics
from posejax.scene import labels

N, S = 12, 16


def _scene(tmp_path):
  rng = np.random.default_rng(0)
  r = geometry.random_rotations(N, rng)
  p = rng.normal(size=(N, 3)) * 5
  rows = geometry.label_from_pose(r, p)
  images = np.zeros((N, S, S, 3), np.uint8)
  images[:, :, :, 0] = np.arange(N)[:, None, None] * 10  # frame id in red
  scene = tmp_path / "scene"
  names = [f"frame_{i:06d}" for i in range(N)]
  shards.write_shard(scene / "shards", "testA", 0, images[:7], rows[:7],
                     names[:7])
  shards.write_shard(scene / "shards", "testA", 1, images[7:], rows[7:],
                     names[7:])
  shards.write_manifest(scene / "shards", {"testA": 2}, {"image_size": S})
  shards.write_shard(scene / "synth" / "tiny", "testB", 0, images, rows, names)
  shards.write_manifest(scene / "synth" / "tiny", {"testB": 1},
                        {"image_size": S})
  (scene / "scene.json").write_text(json.dumps({"shard_size": S}))
  return scene, rows


class IndexPredictor:
  """Answers frame i's true pose moved by i cm and turned 1.1 i degrees."""

  def __init__(self, scene, rows):
    self.rows = rows
    self.config = ml_collections.ConfigDict({
        "scene_dir": str(scene), "synth_name": "", "preset": "tiny",
        "model": {"name": "googlenet"}})
    self.num_params = 1000
    self.calls = []

  def __call__(self, images):
    self.calls.append(images.shape)
    assert images.dtype == np.uint8 and images.shape[1:] == (S, S, 3)
    idx = np.rint(images[:, S // 2, S // 2, 0] / 10).astype(int)
    r_wc, p = geometry.pose_from_label(self.rows[idx])
    turn = geometry.matrix_from_euler(
        np.stack([np.zeros(len(idx)), 1.1 * idx, np.zeros(len(idx))],
                 -1)) @ geometry.R0.T  # a pure turn about world z
    return geometry.label_from_pose(turn @ r_wc,
                                    p + np.array([0.01, 0, 0]) * idx[:, None])


def test_evaluate_writes_known_summary_and_frames(tmp_path):
  scene, rows = _scene(tmp_path)
  pred = IndexPredictor(scene, rows)
  work = tmp_path / "run"
  s = evaluation.evaluate(pred, work, "testA", batch_size=5, progress=False)
  want_pos = np.arange(N) * 0.01
  want_rot = 1.1 * np.arange(N)  # a yaw turn is its geodesic angle
  assert s["count"] == N
  # Shards store float32 poses: micrometre-level agreement is all there is.
  assert s["median_position_m"] == pytest.approx(np.median(want_pos), abs=1e-5)
  assert s["mean_rotation_deg"] == pytest.approx(np.mean(want_rot), abs=1e-6)
  assert s["recall_0.25m_2deg"] == pytest.approx(2 / N)  # i = 0, 1
  assert s["recall_1m_1deg"] == pytest.approx(1 / N)
  assert s["model_size_mb"] == pytest.approx(4000 / 2**20)
  assert s["inference_ms_per_image"] > 0
  assert pred.calls[:3] == [(5, S, S, 3)] * 2 + [(2, S, S, 3)]
  on_disk = json.loads((work / "eval" / "testA.json").read_text())
  assert on_disk["median_rotation_deg"] == pytest.approx(
      s["median_rotation_deg"])
  frames = evaluation.read_frames_csv(work / "eval" / "testA.csv")
  assert frames["names"][3] == "frame_000003"
  np.testing.assert_allclose(frames["position_error_m"], want_pos, atol=1e-6)
  np.testing.assert_allclose(frames["rotation_error_deg"], want_rot, atol=1e-4)
  np.testing.assert_allclose(frames["true"], rows, atol=1e-6)


def test_an_explicit_step_is_scored_beside_the_final_scores(tmp_path):
  # `evaluate --step N` must not replace W/eval/, which sweeps, the demo
  # report and the figures read as the run's final scores.
  scene, rows = _scene(tmp_path)
  pred = IndexPredictor(scene, rows)
  work = tmp_path / "run"
  assert evaluation.eval_dir(work) == work / "eval"
  evaluation.evaluate(pred, work, "testA", progress=False)
  final = (work / "eval" / "testA.json").read_bytes()
  step_dir = evaluation.eval_dir(work, 800)
  assert step_dir == work / "eval" / "step_800"
  evaluation.evaluate(pred, work, "testA", progress=False, out_dir=step_dir)
  assert (step_dir / "testA.json").exists() and (step_dir / "testA.csv").exists()
  assert (work / "eval" / "testA.json").read_bytes() == final


def test_split_specs_resolve_to_the_scene_layout(tmp_path):
  scene, rows = _scene(tmp_path)
  pred = IndexPredictor(scene, rows)
  # PoseNet* has no synth_name; testB falls back to the preset's synthesis.
  root, split, name = evaluation.resolve_split(pred.config, "testB")
  assert root == scene / "synth" / "tiny" and (split, name) == ("testB",
                                                               "testB")
  s = evaluation.evaluate(pred, tmp_path / "run", "synth/tiny:testB",
                          progress=False)
  assert (tmp_path / "run" / "eval" / "tiny-testB.json").exists()
  assert s["count"] == N
  with pytest.raises(evaluation.EvalError, match="no split 'train'"):
    evaluation.evaluate(pred, tmp_path / "run", f"{scene / 'shards'}:train")
  with pytest.raises(evaluation.EvalError, match="DIR:SPLIT"):
    evaluation.resolve_split(pred.config, "testD")


def test_evaluate_cli_rejects_a_non_workdir(tmp_path, capsys):
  assert evaluate.main(["--workdir", str(tmp_path / "nope")]) == 2
  assert "no config.json" in capsys.readouterr().err


def test_poses_write_csv_and_cambridge(tmp_path):
  _, rows = _scene(tmp_path)
  names = [f"im{i}.png" for i in range(N)]
  out = poses.Poses(names, rows)
  out.to_csv(tmp_path / "p.csv")
  got_names, got = labels.read(tmp_path / "p.csv")
  assert got_names == names
  np.testing.assert_allclose(got, rows, atol=1e-6)
  out.write(tmp_path / "cam.txt", "cambridge")
  lines = (tmp_path / "cam.txt").read_text().splitlines()
  assert lines[1].startswith("ImageFile, Camera Position")
  vals = np.array([[float(v) for v in ln.split()[1:]] for ln in lines[3:]])
  np.testing.assert_allclose(vals[:, :3], rows[:, :3], atol=1e-6)
  assert geometry.quat_error_deg(vals[:, 3:], rows[:, 3:7]).max() < 1e-4


def test_colmap_export_reads_back_in_pycolmap(tmp_path):
  scene, rows = _scene(tmp_path)
  model = tmp_path / "model"
  model.mkdir()
  poses.write_rows(model / "images.txt", [f"f{i}.jpg" for i in range(N)],
                   rows, "colmap")
  (model / "cameras.txt").write_text("1 PINHOLE 16 16 10 10 8 8\n")
  (model / "points3D.txt").write_text("")
  np.save(tmp_path / "rows.npy", rows)
  # Its own process: pycolmap and Pillow's zlib must not share one.
  code = f"""
import numpy as np, pycolmap
from posejax import geometry
rec = pycolmap.Reconstruction({str(model)!r})
rows = np.load({str(tmp_path / 'rows.npy')!r})
for image_id, im in rec.images.items():
  i = int(im.name[1:-4])
  cw = im.cam_from_world()
  r_wc, p = geometry.pose_from_label(rows[i])
  assert np.allclose(cw.rotation.matrix(), r_wc.T, atol=1e-6), im.name
  assert np.allclose(-cw.rotation.matrix().T @ cw.translation, p, atol=1e-5)
print(len(rec.images))
"""
  res = subprocess.run([sys.executable, "-c", code], capture_output=True,
                       text=True, check=False)
  assert res.returncode == 0, res.stderr
  assert res.stdout.strip() == str(N)


def test_predict_cli_bad_image(tmp_path, capsys):
  work = tmp_path / "run"
  work.mkdir()
  (work / "config.json").write_text("{}")
  assert predict.main(["--workdir", str(work), str(tmp_path / "missing.jpg"),
                       "--out", str(tmp_path / "p.csv")]) == 2
  assert "missing.jpg: no such image file" in capsys.readouterr().err
  assert predict.main(["--workdir", str(work), str(tmp_path / "missing.jpg"),
                       "--out", str(tmp_path / "no" / "p.csv")]) == 2
  assert "--out's folder does not exist" in capsys.readouterr().err

def _demo(*args, timeout=1200):
  return subprocess.run([sys.executable, "-m", "posejax.demo", *args],
                        capture_output=True, text=True, check=False,
                        timeout=timeout)


@pytest.mark.slow
def test_own_capture_in_one_command(tmp_path):
  """Issue 21: `demo --video` on a user's file (here a procedural walk,
  renamed): every stage runs, the report names the capture and its units,
  and the take-away predict command is tried on held-out frames."""
  procedural = pytest.importorskip("posejax.scene.procedural")
  import shutil  # pylint: disable=g-import-not-at-top
  cap = tmp_path / "cap"
  procedural.make_capture("courtyard", "tiny", cap, progress=False)
  video = tmp_path / "plaza.mp4"
  shutil.copy(cap / "video.mp4", video)
  out = tmp_path / "r"
  res = _demo("--video", str(video), "--preset", "tiny", "--out", str(out))
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  md = (out / "report.md").read_text()
  assert md.startswith("# posejax demo: plaza, preset tiny")
  assert f"video ({video.resolve()})" in md
  scene = json.loads((out / "scene" / "scene.json").read_text())
  units = "m" if scene["alignment"]["metric"] else "SfM units"
  assert f"positions in {units}" in md and f"units **{scene['units']}**" in md
  assert "## Localize new photos" in md and "posejax.predict --model" in md
  # The synthesized photos judged against the real frames, with the grid.
  assert "Fidelity of the dense model at real frames' poses" in md
  assert "| testA |" in md and "| train, leave-one-out |" in md
  assert "real | dense render at testA poses" in md
  took = json.loads((out / "results.json").read_text())
  assert took["results"]["googlepose_dagger"]["testA"]["count"] > 0
  assert (out / "googlepose_dagger" / "predict_testA_frames.csv").exists()


@pytest.mark.slow
def test_captures_that_cannot_work_end_in_one_line(tmp_path):
  """A 2-second video and a folder of 3 unrelated photos: one line that
  says what to record differently, exit 2, no report."""
  from test_video import write_video  # pylint: disable=g-import-not-at-top
  write_video(tmp_path / "short.mp4", 60)
  photos = tmp_path / "three"
  photos.mkdir()
  for i in range(3):
    rng = np.random.default_rng(i)
    Image.fromarray(np.kron(rng.integers(0, 256, (48, 64, 3), np.uint8),
                            np.ones((4, 4, 1), np.uint8))).save(
                                photos / f"{i}.png")
  for src, says in ((["--video", str(tmp_path / "short.mp4")],
                     "record a longer video"),
                    (["--images", str(photos)], "posejax needs at least 10")):
    out = tmp_path / ("r" + src[0])
    res = _demo(*src, "--preset", "tiny", "--out", str(out))
    assert res.returncode == 2, res.stderr[-2000:]
    errors = [l for l in res.stderr.splitlines() if l.startswith("error")]
    assert len(errors) == 1 and says in errors[0], res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert not (out / "report.md").exists()
    assert not (out / "results.json").exists()

@pytest.mark.slow
def test_tiny_demo_end_to_end(tmp_path):
  """The main job at the tiny preset: every stage's real CLI, then the
  report, the figures and predict on a real frame."""
  out = tmp_path / "demo"
  res = subprocess.run([sys.executable, "-m", "posejax.demo", "--out",
                        str(out), "--preset", "tiny"], capture_output=True,
                       text=True, check=False, timeout=900)
  assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
  results = json.loads((out / "results.json").read_text())
  for key in ("posenet_star", "googlepose_dagger"):
    for split in ("testA", "testB", "testC"):
      s = results["results"][key][split]
      assert s["count"] > 0 and np.isfinite(s["median_position_m"])
  report_md = (out / "report.md").read_text()
  assert "GoogLePose†" in report_md and "PoseNet*" in report_md
  for png in ("map_googlepose_dagger_testA.png", "cdf_testA.png",
              "photos.png", "curves_googlepose_dagger.png",
              "curves_posenet_star.png", "cdf_testC.png",
              "offpath_testC.png", "coverage_map.png"):
    assert Image.open(out / "figures" / png).format == "PNG"
  # The baselines that learn nothing sit in the table, and the report says
  # how much of the place the synthesized photos show.
  for key in ("retrieval_real", "retrieval_synth"):
    assert results["results"][key]["testA"]["count"] > 0
  assert "Retrieval (real train frames)" in report_md
  assert "Coverage of the synthesized photos" in report_md
  # testC, off the path: in Table 2, against offset and turn, and the
  # retrieval floor said for it.
  assert "testsetC (real, off the path)" in report_md
  assert "## Off the path (testC)" in report_md
  assert "On testC beating both retrieval rows" in report_md
  assert results["results"]["retrieval_synth"]["testC"]["count"] > 0
  timings = json.loads((out / "timings.json").read_text())["stages"]
  assert timings["prepare"]["status"] == "ok"
  # Resuming redoes nothing.
  res = subprocess.run([sys.executable, "-m", "posejax.demo", "--out",
                        str(out), "--preset", "tiny"], capture_output=True,
                       text=True, check=False, timeout=600)
  assert res.returncode == 0, res.stderr[-3000:]
  assert "prepare: already complete" in res.stdout
  # The demo exported the localizer, and predict with the file reproduces
  # evaluate's poses for the held-out frame files; so does the file loaded
  # in a new process with the scene directory moved away, and the ONNX
  # export of it (a tiny-trained model, 8 frames).
  assert "posejax.export --workdir" in report_md
  model = out / "googlepose_dagger.posejax"
  assert model.exists()
  frames_csv = evaluation.read_frames_csv(
      out / "googlepose_dagger" / "eval" / "testA.csv")
  names8 = list(frames_csv["names"][:8])
  (tmp_path / "queries").mkdir()
  frames = [tmp_path / "queries" / f"{n}.jpg" for n in names8]
  for f in frames:
    shutil.copy(out / "scene" / "frames" / f.name, f)
  want = frames_csv["pred"][:8]
  hidden = tmp_path / "scene_moved"
  (out / "scene").rename(hidden)
  try:
    code = (
        "import sys, numpy as np, posejax\n"
        "from posejax import onnx_export\n"
        f"loc = posejax.load({str(model)!r})\n"
        f"p = loc.predict({[str(f) for f in frames]!r})\n"
        "np.save(sys.argv[1], p.rows)\n"
        f"onnx_export.export(loc, {str(tmp_path / 'm.onnx')!r})\n"
        f"s = onnx_export.OnnxLocalizer({str(tmp_path / 'm.onnx')!r})\n"
        "x = np.stack([loc.prepare(f) for f in "
        f"{[str(f) for f in frames]!r}])\n"
        "np.save(sys.argv[2], s(x))\n")
    res = subprocess.run([sys.executable, "-c", code,
                          str(tmp_path / "jax.npy"), str(tmp_path / "onnx.npy")],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
  finally:
    hidden.rename(out / "scene")
  got = np.load(tmp_path / "jax.npy")
  np.testing.assert_allclose(got[:, :3], want[:, :3], atol=1e-5)
  rot = metrics.errors(got, want)[1]
  assert rot.max() < 1e-4, rot
  onnx_rows = np.load(tmp_path / "onnx.npy").astype(np.float64)
  np.testing.assert_allclose(onnx_rows[:, :3], got[:, :3], atol=1e-4)
  # 30 tiny steps leave the yaw (sin, cos) head near (0, 0), where atan2
  # turns float32 rounding into up to 1e-3 deg (CI saw 1.02e-3 once; the
  # demo's trained model agrees to 1.3e-5 deg): tests/test_localizer.py.
  assert metrics.errors(onnx_rows, got)[1].max() < 1e-2
  csv_out = tmp_path / "poses.csv"
  # The same with render and refine against the dense model.
  res = subprocess.run([sys.executable, "-m", "posejax.predict", "--workdir",
                        str(out / "googlepose_dagger"), *map(str, frames),
                        "--out", str(csv_out), "--refine"],
                       capture_output=True, text=True, check=False)
  assert res.returncode == 0, res.stderr[-3000:]
  assert np.all(np.isfinite(labels.read(csv_out)[1]))
  assert "testA+refine" in results["results"]["googlepose_dagger"]
  assert "render-and-refine" in report_md
  # The experiments that need a real scene but no training: testA re-lit
  # by the procedural place, and structure-based localization.
  from posejax.eval import sweeps
  scene = out / "scene"
  specs = sweeps.load_experiment("experiments/robustness.py").build_test_sets(
      scene)
  noon = shards.ShardedSplit(scene / "robustness" / "noon", "testA")
  real = shards.ShardedSplit(scene / "shards", "testA")
  assert noon.all_names() == real.all_names()
  # The true pose re-rendered at the capture's own lighting is the frame.
  diff = np.abs(noon[0]["image"].astype(int) - real[0]["image"]).mean()
  assert diff < 12, diff
  assert len(specs) == 3
  ctx = sweeps.Context(preset="tiny", scene_dir=str(scene),
                       results_dir=str(tmp_path / "results"))
  text, data = sweeps.load_experiment("experiments/structure_based.py").run(ctx)
  assert data["accuracy"]["count"] >= 1, text
  assert data["accuracy"]["median_position_m"] < 1.0, text
  assert [m["points"] for m in data["maps"]] == sorted(
      m["points"] for m in data["maps"])


def _retrieval_scene(tmp_path):
  """Real train frames of textured noise, and testA: the same frames
  darkened and noisier, so each query has one right neighbour."""
  rng = np.random.default_rng(3)
  n, s = 20, 40
  rows = geometry.label_from_pose(geometry.random_rotations(n, rng),
                                  rng.normal(size=(n, 3)) * 5)
  base = rng.uniform(0, 255, (n, s, s, 3))
  query = np.clip(0.7 * base + 30 + rng.normal(0, 10, base.shape), 0, 255)
  scene = tmp_path / "scene"
  names = [f"frame_{i:06d}" for i in range(n)]
  shards.write_shard(scene / "shards", "train", 0, base.astype(np.uint8),
                     rows, names)
  shards.write_shard(scene / "shards", "testA", 0, query.astype(np.uint8),
                     rows, names)
  shards.write_manifest(scene / "shards", {"train": 1, "testA": 1},
                        {"image_size": s})
  return scene, rows, base.astype(np.uint8)


def test_thumbnails_are_zero_mean_unit_norm_and_ignore_brightness():
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  img = rng.uniform(0, 200, (3, 45, 45, 3)).astype(np.uint8)
  t = retrieval.thumbnails(img)
  assert t.shape == (3, 32 * 32)
  np.testing.assert_allclose(t.mean(1), 0, atol=1e-6)
  np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1, rtol=1e-5)
  brighter = retrieval.thumbnails((img.astype(int) + 40).astype(np.uint8))
  np.testing.assert_allclose(brighter, t, atol=1e-5)


def test_retrieval_copies_the_nearest_train_frames_pose(tmp_path):
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  scene, rows, base = _retrieval_scene(tmp_path)
  predictor = retrieval.Predictor(scene, "real")
  np.testing.assert_allclose(predictor(base[::-1]), rows[::-1])
  summary = evaluation.evaluate(predictor, tmp_path / "w", "testA",
                                progress=False)
  assert summary["median_position_m"] < 1e-5
  assert summary["model"] == "retrieval_real"


def test_retrieval_on_every_kth_frame_finds_only_those(tmp_path):
  """A thinned database holds frames 0, 3, 6, ...: those queries find
  themselves, and the CLI refuses --every without --retrieval."""
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  scene, rows, base = _retrieval_scene(tmp_path)
  predictor = retrieval.Predictor(scene, "real", every=3)
  assert predictor.config.retrieval.size == 7
  assert predictor.names == [f"frame_{i:06d}" for i in range(0, 20, 3)]
  np.testing.assert_allclose(predictor(base[::3]), rows[::3])
  assert not np.allclose(predictor(base[1:2]), rows[1:2])
  with pytest.raises(retrieval.RetrievalError, match="integer k >= 1"):
    retrieval.Predictor(scene, "real", every=0)
  bad = subprocess.run([sys.executable, "-m", "posejax.evaluate", "--every",
                        "2", "--workdir", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=300)
  assert bad.returncode == 2 and "--every" in bad.stderr


def test_evaluate_cli_scores_retrieval(tmp_path):
  scene, _, _ = _retrieval_scene(tmp_path)
  work = tmp_path / "retrieval_real"
  r = subprocess.run([sys.executable, "-m", "posejax.evaluate", "--retrieval",
                      "real", "--scene_dir", str(scene), "--workdir",
                      str(work), "--split", "testA"],
                     capture_output=True, text=True, timeout=300)
  assert r.returncode == 0, r.stderr[-2000:]
  summary = json.loads((work / "eval" / "testA.json").read_text())
  assert summary["count"] == 20 and summary["median_position_m"] < 1e-5
  bad = subprocess.run([sys.executable, "-m", "posejax.evaluate",
                        "--retrieval", "synth", "--scene_dir", str(scene),
                        "--workdir", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=300)
  assert bad.returncode == 2
  assert "synth" in bad.stderr and "manifest.json" in bad.stderr


def test_seeds_aggregate_to_median_and_spread_and_the_claim_uses_the_best_baseline():
  from posejax.eval import report  # pylint: disable=g-import-not-at-top
  def s(p, r):
    return {"testA": {"median_position_m": p, "median_rotation_deg": r,
                      "count": 22, "recall_0.5m_5deg": 0.5}}
  agg = report.aggregate_seeds({"googlepose_dagger": [s(0.5, 1.0), s(0.7, 0.4),
                                                      s(0.9, 0.6)],
                                "posenet_star": [s(2.0, 3.0)],
                                "posenet_star_gn": [s(1.2, 2.0)]})
  a = agg["googlepose_dagger"]["testA"]
  assert (a["median_position_m"], a["median_rotation_deg"]) == (0.7, 0.6)
  assert (a["median_position_m_min"], a["median_position_m_max"]) == (0.5, 0.9)
  assert a["seeds"] == 3
  assert "0.70 (0.50–0.90)" in report.table2_markdown(agg)
  ok, text = report.must_show(agg)
  # Against the stronger PoseNet* in each measure: 1.2 / 0.7 and 2.0 / 0.6.
  assert not ok and "position 1.71x" in text and "rotation 3.33x" in text

def test_off_path_measures_distance_and_turn_from_the_nearest_train_camera(
    tmp_path):
  from posejax.eval import offpath
  train = geometry.label_from_pose(
      geometry.matrix_from_euler(np.zeros((3, 3))),
      np.array([[0.0, 0, 1.5], [10, 0, 1.5], [20, 0, 1.5]]))
  pyr = np.array([[0.0, 30.0, 0.0], [0.0, -10.0, 0.0]])
  query = geometry.label_from_pose(geometry.matrix_from_euler(pyr),
                                   np.array([[10.0, 3.0, 5.0], [1, 0, 1.5]]))
  offset, turn = offpath.off_path(train, query)
  np.testing.assert_allclose(offset, [3.0, 1.0])  # horizontal only
  np.testing.assert_allclose(turn, [30.0, 10.0], atol=1e-9)
  frames = {"true": query, "position_error_m": np.array([2.0, 0.5]),
            "rotation_error_deg": np.array([4.0, 1.0])}
  text = offpath.table({"m": frames}, train, "offset")
  # 1 m lands in the "1 m" bin, 3 m in "3 m"; the rest are empty.
  assert "| m | – | 0.50 / 1.0 | – | 2.00 / 4.0 | – |" in text
  assert "(n=1)" in text and "(n=0)" in text
  png = offpath.figure({"m": frames}, train, tmp_path / "off.png")
  assert Image.open(png).format == "PNG"
