"""Result figures, PNG or as the name says: scene maps, error CDFs, where
the synthesized photos stand and look; and the command that draws them and
the training curves (those are in `training_curves`).

    python -m posejax.eval.figures map --workdir runs/x [--split testA] \
        --out map.png
    python -m posejax.eval.figures cdf runs/a runs/b [--split testA] \
        --out cdf.png
    python -m posejax.eval.figures curves runs/a runs/b --out curves.png
    python -m posejax.eval.figures run_curves runs/a --out curves_a.png
    python -m posejax.eval.figures coverage <scene>/synth/<name> --out map.png

Inputs are the on-disk artifacts only (points.ply, eval/<split>.csv,
metrics.jsonl), so a figure can be redrawn without a model or a GPU.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from posejax import geometry
from posejax import ply
from posejax.eval import metrics
from posejax.eval import training_curves
from posejax.eval.plotting import FigureError, plt, save


def read_points(path, max_points: int = 60_000, seed: int = 0):
  """points.ply (a point cloud or a mesh's vertices) -> ([N, 3], [N, 3] rgb
  0-1), subsampled to max_points for drawing (ply.read_points); the 0-1
  colours are what matplotlib takes."""
  xyz, rgb = ply.read_points(path, max_points, seed, FigureError)
  return xyz, rgb.astype(np.float64) / 255.0


def headings(rows) -> np.ndarray:
  """[N, 10] label rows -> [N, 2] unit top-down viewing directions."""
  r_wc, _ = geometry.pose_from_label(np.asarray(rows, np.float64))
  d = r_wc[..., :2, 2]  # the optical axis (camera z) in world x, y
  return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)


def map_figure(out, true_rows, pred_rows=None, points=None, colors=None,
               title: str = "", arrow_m: float | None = None) -> pathlib.Path:
  """Top-down map: scene points, the true path, predictions with headings."""
  true_rows = np.asarray(true_rows, np.float64)
  pred_rows = None if pred_rows is None else np.asarray(pred_rows, np.float64)
  t = true_rows[:, :2]
  # Stray SfM points far outside the place would shrink the path to a dot:
  # frame the path, the predictions and the bulk (5-95 %) of the points.
  xy = [t] + ([pred_rows[:, :2]] if pred_rows is not None else [])
  if points is not None and len(points):
    xy.append(np.percentile(points[:, :2], [5, 95], axis=0))
  xy = np.concatenate(xy)
  lo, hi = xy.min(0), xy.max(0)
  extent = max(float(np.max(hi - lo)), 1e-3)
  arrow_m = arrow_m or extent / 30
  pad = max(0.05 * extent, 2 * arrow_m)
  fig, ax = plt.subplots(figsize=(7, 7))
  if points is not None and len(points):
    ax.scatter(points[:, 0], points[:, 1], s=1.5, c=colors, alpha=0.6,
               linewidths=0, rasterized=True)
  ax.plot(t[:, 0], t[:, 1], "-", color="black", lw=1, label="true path")
  dt = headings(true_rows) * arrow_m
  ax.quiver(t[:, 0], t[:, 1], dt[:, 0], dt[:, 1], color="black", angles="xy",
            scale_units="xy", scale=1, width=0.003)
  if pred_rows is not None:
    p = pred_rows[:, :2]
    for a, b in zip(t, p):  # residual lines show which frame went where
      ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="tab:red", lw=0.4,
              alpha=0.6)
    dp = headings(pred_rows) * arrow_m
    ax.quiver(p[:, 0], p[:, 1], dp[:, 0], dp[:, 1], color="tab:red",
              angles="xy", scale_units="xy", scale=1, width=0.003,
              label="predicted")
  ax.set_xlim(lo[0] - pad, hi[0] + pad)
  ax.set_ylim(lo[1] - pad, hi[1] + pad)
  ax.set_aspect("equal")
  ax.set_xlabel("x (m)")
  ax.set_ylabel("y (m)")
  ax.legend(loc="upper right")
  ax.set_title(title or "top-down map")
  return save(fig, out)


def cdf_figure(out, curves: dict, title: str = "") -> pathlib.Path:
  """Error CDFs, one line per model: {label: (position_m, rotation_deg)}."""
  if not curves:
    raise FigureError("cdf_figure needs at least one model")
  fig, axes = plt.subplots(1, 2, figsize=(11, 4))
  for label, (pos, rot) in curves.items():
    for ax, values in zip(axes, (pos, rot)):
      v, f = metrics.cdf(values)
      ax.step(np.concatenate([[0], v]), np.concatenate([[0], f]), where="post",
              label=f"{label} (median {np.median(values):.2f})")
  for ax, unit in zip(axes, ("position error (m)", "rotation error (deg)")):
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlabel(unit)
    ax.set_ylabel("fraction of frames")
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
  fig.suptitle(title or "error CDF")
  return save(fig, out)


def photos_figure(out, rows: dict, per_row: int = 8) -> pathlib.Path:
  """A grid of photos, one row per source ({label: uint8 [N, S, S, 3]}):
  synthesized photos beside real frames, to see what the model learns from."""
  if not rows:
    raise FigureError("no photos to show")
  fig, axes = plt.subplots(len(rows), 1, figsize=(2 * per_row, 2.2 * len(rows)),
                           squeeze=False)
  for ax, (name, images) in zip(axes[:, 0], rows.items()):
    images = np.asarray(images)[:per_row]
    if len(images) == 0:
      raise FigureError(f"{name}: no photos")
    ax.imshow(np.concatenate(list(images), axis=1))
    ax.set_title(name, fontsize=9, loc="left")
    ax.axis("off")
  return save(fig, out)


def coverage_map_figure(synth_dir, out) -> pathlib.Path:
  """Top-down: train photos by coverage, train cameras, testC; and the
  headings of the photos and of testC off the nearest train camera's."""
  from scipy.spatial import cKDTree  # pylint: disable=g-import-not-at-top
  from posejax import shards  # pylint: disable=g-import-not-at-top
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  synth_dir = pathlib.Path(synth_dir)
  scene_dir = synth_dir.parent.parent
  photos = shards.ShardedSplit(synth_dir, "train").all_poses().astype(
      np.float64)
  cov = coverage.recorded(shards.read_manifest(synth_dir), "train")
  _, train = labels.read(scene_dir / "labels" / "train.csv")
  test_c = scene_dir / "labels" / "testC.csv"
  queries = labels.read(test_c)[1] if test_c.exists() else np.zeros((0, 10))
  tree = cKDTree(train[:, :3])
  yaw_t = geometry.euler_from_matrix(geometry.pose_from_label(train)[0])[:, 1]

  def yaw_off(rows):
    if not len(rows):
      return np.zeros(0)
    yaw = geometry.euler_from_matrix(geometry.pose_from_label(rows)[0])[:, 1]
    return geometry.wrap_deg(yaw - yaw_t[tree.query(rows[:, :3])[1]])

  fig, (ax, hx) = plt.subplots(1, 2, figsize=(13, 6),
                               gridspec_kw={"width_ratios": [1.6, 1]})
  sc = ax.scatter(photos[:, 0], photos[:, 1], s=3, linewidths=0,
                  c=cov if cov is not None else "tab:blue", cmap="viridis",
                  vmin=0, vmax=1, rasterized=True)
  if cov is not None:
    fig.colorbar(sc, ax=ax, shrink=0.7, label="photo coverage")
  ax.plot(train[:, 0], train[:, 1], "-", color="black", lw=1,
          label="train cameras")
  xy = np.concatenate([photos[:, :2], train[:, :2], queries[:, :2]])
  lo, hi = xy.min(0), xy.max(0)
  arrow = max(float(np.max(hi - lo)), 1e-3) / 30
  if len(queries):
    d = headings(queries) * arrow
    ax.quiver(queries[:, 0], queries[:, 1], d[:, 0], d[:, 1], color="tab:red",
              angles="xy", scale_units="xy", scale=1, width=0.004,
              label="testC")
  ax.set_xlim(lo[0] - 2 * arrow, hi[0] + 2 * arrow)
  ax.set_ylim(lo[1] - 2 * arrow, hi[1] + 2 * arrow)
  ax.set_aspect("equal")
  ax.set_xlabel("x")
  ax.set_ylabel("y")
  ax.legend(loc="upper right", fontsize=8)
  ax.set_title(f"{len(photos)} train photos of {synth_dir.name}")
  bins = np.linspace(-180, 180, 37)
  hx.hist(yaw_off(photos), bins, density=True, alpha=0.6, label="train photos")
  if len(queries):
    hx.hist(yaw_off(queries), bins, density=True, alpha=0.6, label="testC",
            color="tab:red")
  hx.set_xlabel("heading off the nearest train camera's (°)")
  hx.set_ylabel("density")
  hx.legend(fontsize=8)
  fig.tight_layout()
  return save(fig, out)


def _run_label(workdir: pathlib.Path) -> str:
  return workdir.name


def main(argv=None) -> int:
  from posejax import configlib  # pylint: disable=g-import-not-at-top
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  parser = argparse.ArgumentParser(prog="python -m posejax.eval.figures",
                                   description=__doc__.split("\n")[0])
  sub = parser.add_subparsers(dest="kind", required=True)
  m = sub.add_parser("map")
  m.add_argument("--workdir", required=True)
  m.add_argument("--split", default="testA")
  m.add_argument("--out", required=True)
  c = sub.add_parser("cdf")
  c.add_argument("workdirs", nargs="+")
  c.add_argument("--split", default="testA")
  c.add_argument("--out", required=True)
  k = sub.add_parser("curves")
  k.add_argument("workdirs", nargs="+")
  k.add_argument("--out", required=True)
  r = sub.add_parser("run_curves")
  r.add_argument("workdir")
  r.add_argument("--out", required=True)
  v = sub.add_parser("coverage")
  v.add_argument("synth_dir")
  v.add_argument("--out", required=True)
  args = parser.parse_args(argv)
  try:
    if args.kind == "map":
      w = pathlib.Path(args.workdir)
      config = configlib.from_json_file(w / "config.json")
      _, _, name = evaluation.resolve_split(config, args.split)
      frames = evaluation.read_frames_csv(w / "eval" / f"{name}.csv")
      ply = pathlib.Path(str(config.scene_dir)) / "points.ply"
      pts, cols = read_points(ply) if ply.exists() else (None, None)
      map_figure(args.out, frames["true"], frames["pred"], pts, cols,
                 title=f"{w.name} on {args.split}")
    elif args.kind == "cdf":
      curves = {}
      for w in map(pathlib.Path, args.workdirs):
        config = configlib.from_json_file(w / "config.json")
        _, _, name = evaluation.resolve_split(config, args.split)
        f = evaluation.read_frames_csv(w / "eval" / f"{name}.csv")
        curves[_run_label(w)] = (f["position_error_m"], f["rotation_error_deg"])
      cdf_figure(args.out, curves, title=f"error CDF on {args.split}")
    elif args.kind == "coverage":
      coverage_map_figure(args.synth_dir, args.out)
    elif args.kind == "run_curves":
      w = pathlib.Path(args.workdir)
      training_curves.run_curves_figure(
          args.out, training_curves.read_metrics(w / "metrics.jsonl"),
          title=w.name)
    else:
      runs = {_run_label(pathlib.Path(w)):
              training_curves.read_metrics(pathlib.Path(w) / "metrics.jsonl")
              for w in args.workdirs}
      training_curves.curves_figure(args.out, runs)
  except (FigureError, evaluation.EvalError, configlib.ConfigError,
          OSError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  print(f"wrote {args.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
