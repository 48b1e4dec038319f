"""Figures: PNGs drawn from on-disk artifacts, with what they claim to show."""

import json

import numpy as np
import pytest
from PIL import Image

from posejax import atomic
from posejax import geometry
from posejax.eval import figures
from posejax.eval import plotting
from posejax.eval import training_curves


def _path_rows(n=30, seed=0):
  rng = np.random.default_rng(seed)
  t = np.linspace(0, 2 * np.pi, n)
  p = np.stack([10 * np.cos(t), 10 * np.sin(t), np.full(n, 1.6)], -1)
  pyr = np.stack([np.zeros(n), np.rad2deg(t), np.zeros(n)], -1)
  rows = geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)
  noisy = rows.copy()
  noisy[:, :3] += rng.normal(scale=0.5, size=(n, 3))
  return rows, noisy


def _red_pixels(path):
  a = np.asarray(Image.open(path).convert("RGB")).astype(int)
  # matplotlib's tab:red is (214, 39, 40).
  return int(np.sum((np.abs(a - [214, 39, 40]).sum(-1) < 60)))


def test_map_draws_points_path_and_predictions(tmp_path):
  import trimesh
  true, pred = _path_rows()
  rng = np.random.default_rng(0)
  xyz = rng.uniform(-12, 12, size=(5000, 3))
  rgb = np.tile([[0, 128, 255, 255]], (5000, 1)).astype(np.uint8)
  ply = tmp_path / "points.ply"
  trimesh.PointCloud(xyz, colors=rgb).export(ply)
  pts, cols = figures.read_points(ply, max_points=1000)
  assert pts.shape == (1000, 3) and cols.shape == (1000, 3)
  np.testing.assert_allclose(cols[0], [0, 128 / 255, 1.0], atol=1e-6)
  without = figures.map_figure(tmp_path / "a.png", true, None, pts, cols)
  with_pred = figures.map_figure(tmp_path / "b.png", true, pred, pts, cols)
  assert Image.open(without).format == "PNG"
  assert _red_pixels(with_pred) > 50 * max(_red_pixels(without), 1)
  assert not [p for p in tmp_path.iterdir() if atomic.is_tmp(p)]


def test_headings_follow_yaw():
  # yaw 0 looks along +y, yaw 90 along -x (docs/conventions.md).
  pyr = np.array([[0.0, 0.0, 0.0], [0.0, 90.0, 0.0], [30.0, 180.0, 5.0]])
  rows = geometry.label_from_pose(geometry.matrix_from_euler(pyr),
                                  np.zeros((3, 3)))
  np.testing.assert_allclose(figures.headings(rows),
                             [[0, 1], [-1, 0], [0, -1]], atol=1e-9)


def test_cdf_and_curves(tmp_path):
  rng = np.random.default_rng(0)
  out = figures.cdf_figure(tmp_path / "cdf.png", {
      "a": (rng.exponential(1, 50), rng.exponential(2, 50)),
      "b": (rng.exponential(3, 50), rng.exponential(5, 50))})
  assert Image.open(out).size[0] > 500
  run = tmp_path / "run"
  run.mkdir()
  (run / "metrics.jsonl").write_text("\n".join(
      json.dumps({"step": s, "train/loss": 10 / (s + 1),
                  **({"testA/median_position_m": 5 / (s + 1)} if s % 5 == 0
                     else {})}) for s in range(20)))
  recs = training_curves.read_metrics(run / "metrics.jsonl")
  assert len(recs) == 20
  out = training_curves.curves_figure(tmp_path / "curves.png", {"run": recs})
  assert Image.open(out).format == "PNG"
  with pytest.raises(plotting.FigureError, match="none of"):
    training_curves.curves_figure(tmp_path / "x.png", {"run": [{"step": 0}]})


def test_bad_metrics_file_names_the_line(tmp_path):
  p = tmp_path / "metrics.jsonl"
  p.write_text('{"step": 0}\nnot json\n')
  with pytest.raises(plotting.FigureError, match=r"metrics.jsonl:2"):
    training_curves.read_metrics(p)


def test_run_curves_draw_every_logged_part(tmp_path):
  rows = []
  for step in range(25, 301, 25):
    row = {"step": step, "train/loss": 3.0 / step, "train/grad_norm": 10.0,
           "train/lr": 1e-3, "train/loss_main_position": 1.0 / step,
           "train/loss_main_rotation": 2.0 / step,
           "train/abs_residual_x": 5.0 / step, "train/abs_residual_yaw": 1.0,
           "train/median_position_m": 4.0, "train/median_rotation_deg": 5.0}
    if step % 100 == 0:
      row.update({"testA/median_position_m": 3.0, "testB/median_rotation_deg": 6.0})
    rows.append(row)
  out = training_curves.run_curves_figure(tmp_path / "c.png", rows, title="run")
  assert Image.open(out).size[0] > 1000
  with pytest.raises(plotting.FigureError):
    training_curves.run_curves_figure(tmp_path / "none.png", [])
  assert not (tmp_path / "none.png").exists()
  # A sweep's results link each run's curves with its max / first loss.
  work = tmp_path / "runs" / "a_seed0"
  work.mkdir(parents=True)
  rows[3]["train/loss"] = 4 * rows[0]["train/loss"]  # a spike at step 100
  (work / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n"
                                              for r in rows))
  lines = training_curves.sweep_curves(
      [{"name": "a_seed0", "workdir": str(work)},
       {"name": "failed_seed0", "workdir": str(tmp_path / "gone")},
       {"name": "no_workdir"}], tmp_path / "results", "exp")
  assert lines[-1] == ("- [a_seed0](exp/curves_a_seed0.png) (max / first "
                       "loss 4.00)")
  assert len(lines) == 4  # heading, blank, blank, one run
  assert Image.open(tmp_path / "results" / "exp" /
                    "curves_a_seed0.png").size[0] > 1000
  # The CLI reads a workdir's metrics.jsonl.
  work = tmp_path / "w"
  work.mkdir()
  (work / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
  assert figures.main(["run_curves", str(work), "--out",
                       str(tmp_path / "cli.png")]) == 0
  # The format follows the name: a .jpg is a JPEG, not a PNG misnamed.
  assert figures.main(["run_curves", str(work), "--out",
                       str(tmp_path / "cli.jpg")]) == 0
  assert Image.open(tmp_path / "cli.jpg").format == "JPEG"
  with pytest.raises(plotting.FigureError, match="cli.gif.*format"):
    training_curves.run_curves_figure(tmp_path / "cli.gif", rows)
  assert not list(tmp_path.glob("cli.gif*"))


def test_photo_grid_shows_each_source_as_a_row(tmp_path):
  rng = np.random.default_rng(0)
  rows = {"real": rng.integers(0, 255, (8, 32, 32, 3), dtype=np.uint8),
          "synthesized": np.zeros((5, 32, 32, 3), np.uint8)}
  out = figures.photos_figure(tmp_path / "p.png", rows)
  assert Image.open(out).format == "PNG"
  with pytest.raises(plotting.FigureError, match="empty"):
    figures.photos_figure(tmp_path / "q.png",
                          {"empty": np.zeros((0, 8, 8, 3), np.uint8)})
