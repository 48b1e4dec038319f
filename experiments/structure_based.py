"""Structure-based localization of testA against the SfM map, and its cost.

    python -m posejax.sweep experiments/structure_based.py \
        --scene_dir data/stadium [--set regressors=runs/table2]

The paper's "point cloud" genre: each held-out frame's SIFT features are
matched directly to the 3D points of the SfM model (exact nearest neighbour
over one descriptor per point, Lowe ratio 0.8), then LO-RANSAC PnP with
refinement (pycolmap) gives the pose, mapped to the world frame by the
scene's alignment. Accuracy is scored against the true poses
(labels/testA_gt.csv) where the scene has them: the testA labels themselves
come from registering the same frames to the same model, so scoring against
them would be circular.

The O(1) claim: time and memory per query as the map grows. Maps are the
points seen by the first 25 / 50 / 100 % of the train frames, then the full
map plus 1x / 3x / 7x distractor points (real descriptors, shuffled over
random positions) to stand for a larger place. Brute-force matching is
linear in the map; a kd-tree or vocabulary would be sub-linear, but memory
stays linear either way. The regressors' time (from their eval JSONs under
--set regressors=ROOT) does not depend on the map at all.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

NAME = "structure_based"
RATIO = 0.8
FRACTIONS = (0.25, 0.5, 1.0)
DISTRACTORS = (1, 3, 7)


def _unit(desc) -> np.ndarray:
  d = np.asarray(desc, np.float32)
  return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)


def _match(q, m_desc, chunk=1024):
  """Query -> map indices passing the ratio test (exact NN on unit vectors)."""
  qi, mi = [], []
  for s in range(0, len(q), chunk):
    sims = q[s:s + chunk] @ m_desc.T
    top2 = np.argpartition(-sims, 1, axis=1)[:, :2]
    s2 = np.take_along_axis(sims, top2, axis=1)
    order = np.argsort(-s2, axis=1)
    best = np.take_along_axis(top2, order[:, :1], axis=1)[:, 0]
    s2 = np.take_along_axis(s2, order, axis=1)
    d1 = np.sqrt(np.maximum(2 - 2 * s2[:, 0], 0))
    d2 = np.sqrt(np.maximum(2 - 2 * s2[:, 1], 0))
    ok = d1 < RATIO * d2
    qi.append(np.nonzero(ok)[0] + s)
    mi.append(best[ok])
  return np.concatenate(qi), np.concatenate(mi)


def _localize(scene_dir: str, seed: int = 0) -> dict:
  """Localizes testA on growing maps (run in a child process, see run)."""
  import pycolmap  # pylint: disable=g-import-not-at-top
  from PIL import Image  # pylint: disable=g-import-not-at-top  # JPEG read only
  pycolmap.logging.minloglevel = 2
  scene_dir = pathlib.Path(scene_dir)
  split = json.loads((scene_dir / "split.json").read_text())
  rec = pycolmap.Reconstruction(str(scene_dir / "sfm" / "0"))
  db = pycolmap.Database.open(str(scene_dir / "sfm" / "database.db"))
  try:
    # One descriptor per 3D point: its first observation's.
    desc_of = {}
    pid_list = list(rec.point3D_ids())
    first = {}
    for pid in pid_list:
      el = rec.point3D(pid).track.elements[0]
      first[pid] = (el.image_id, el.point2D_idx)
    need = sorted({im for im, _ in first.values()})
    for im in need:
      desc_of[im] = np.asarray(db.read_descriptors(im).data)
    m_desc = _unit(np.stack([desc_of[im][j] for im, j in first.values()]))
    m_xyz = np.stack([rec.point3D(p).xyz for p in pid_list])
    seen_by = {}
    for k, pid in enumerate(pid_list):
      for el in rec.point3D(pid).track.elements:
        seen_by.setdefault(el.image_id, []).append(k)
    train_ids = sorted(rec.reg_image_ids(), key=lambda i: rec.image(i).name)
    queries = []
    for name in split["testA"]:
      try:
        qid = db.read_image_with_name(f"{name}.jpg").image_id
      except Exception:  # pylint: disable=broad-except
        continue
      queries.append((name, qid, np.asarray(db.read_keypoints(qid))[:, :2],
                      _unit(np.asarray(db.read_descriptors(qid).data))))
  finally:
    db.close()
  cam = rec.camera(rec.image(train_ids[0]).camera_id)

  maps = []
  for frac in FRACTIONS:
    ids = train_ids[:max(1, int(round(frac * len(train_ids))))]
    keep = np.unique(np.concatenate([seen_by.get(i, []) for i in ids]))
    maps.append((f"{frac:.0%} of train frames", keep, 0))
  full = np.arange(len(pid_list))
  for k in DISTRACTORS:
    maps.append((f"full + {k}x distractors", full, k))

  rng = np.random.default_rng(seed)
  lo, hi = m_xyz.min(0), m_xyz.max(0)
  extraction = pycolmap.FeatureExtractionOptions()
  sift = pycolmap.Sift(extraction, device=pycolmap.Device.cpu)
  t_sift = []
  for name, *_ in queries[:10]:
    gray = np.asarray(Image.open(scene_dir / "frames" / f"{name}.jpg")
                      .convert("L"), np.float32) / 255.0
    t0 = time.perf_counter()
    sift.extract(np.ascontiguousarray(gray))
    t_sift.append(time.perf_counter() - t0)

  rows, poses = [], {}
  for label, keep, k in maps:
    desc, xyz = m_desc[keep], m_xyz[keep]
    if k:
      n = len(desc) * k
      desc = np.concatenate([desc, desc[rng.integers(0, len(desc), n)]
                             [:, rng.permutation(128)]])
      xyz = np.concatenate([xyz, rng.uniform(lo, hi, (n, 3))])
    t_match, t_pnp, ok = [], [], 0
    for name, _, kps, qd in queries:
      t0 = time.perf_counter()
      qi, mi = _match(qd, desc)
      t1 = time.perf_counter()
      res = None
      if len(qi) >= 6:
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = 8.0
        res = pycolmap.estimate_and_refine_absolute_pose(
            kps[qi].astype(np.float64), xyz[mi].astype(np.float64), cam, est)
      t2 = time.perf_counter()
      t_match.append(t1 - t0)
      t_pnp.append(t2 - t1)
      if res is not None and res["num_inliers"] >= 12:
        ok += 1
        if label == maps[2][0]:  # accuracy on the real, full map
          m = np.asarray(res["cam_from_world"].matrix())
          poses[name] = (m[:3, :3].tolist(), m[:3, 3].tolist())
    rows.append({"map": label, "points": int(len(desc)),
                 "map_mb": len(desc) * (128 + 3 * 8) / 2**20,
                 "match_ms": 1000 * float(np.median(t_match)),
                 "pnp_ms": 1000 * float(np.median(t_pnp)),
                 "registered": ok, "queries": len(queries)})
  return {"rows": rows, "poses": poses,
          "sift_ms": 1000 * float(np.median(t_sift)) if t_sift else None,
          "train_frames": len(train_ids)}


def _accuracy(scene_dir: pathlib.Path, poses: dict) -> dict:
  from posejax import geometry  # pylint: disable=g-import-not-at-top
  from posejax.eval import metrics  # pylint: disable=g-import-not-at-top
  from posejax.scene import fitting  # pylint: disable=g-import-not-at-top
  from posejax.scene import labels  # pylint: disable=g-import-not-at-top
  from posejax.scene import scene_dir as sd  # pylint: disable=g-import-not-at-top
  scene = sd.SceneDir(scene_dir).meta
  al = scene["alignment"]
  gt = scene_dir / "labels" / "testA_gt.csv"
  ref = gt if gt.exists() else scene_dir / "labels" / "testA.csv"
  names, rows = labels.read(ref)
  truth = dict(zip(names, rows))
  got = [n for n in poses if n in truth]
  if not got:
    return {"reference": ref.name, "count": 0}
  r_cw = np.array([poses[n][0] for n in got])
  t = np.array([poses[n][1] for n in got])
  r_wc_sfm = np.swapaxes(r_cw, -1, -2)
  p_sfm = geometry.center_from_colmap(r_cw, t)
  r_wc, p = fitting.apply_sim3(al["scale"], np.asarray(al["R"]),
                               np.asarray(al["t"]), r_wc_sfm, p_sfm)
  pred = geometry.label_from_pose(r_wc, p)
  out = metrics.evaluate_rows(pred, np.array([truth[n] for n in got]))
  out["reference"] = ref.name
  out["registered_of"] = len(names)
  out["metric"] = bool(al.get("metric", False))
  return out


def _regressor_times(root) -> dict:
  out = {}
  if not root:
    return out
  for f in sorted(pathlib.Path(root).glob("*/eval/testA.json")):
    s = json.loads(f.read_text())
    out[f.parent.parent.name] = {
        "inference_ms_per_image": s.get("inference_ms_per_image"),
        "model_size_mb": s.get("model_size_mb"),
        "median_position_m": s.get("median_position_m"),
        "median_rotation_deg": s.get("median_rotation_deg")}
  return out


def run(ctx):
  scene_dir = pathlib.Path(ctx.scene_dir)
  if not (scene_dir / "sfm" / "0").exists():
    from posejax.eval import sweeps  # pylint: disable=g-import-not-at-top
    raise sweeps.SweepError(f"{scene_dir}: no SfM model at sfm/0; run "
                            "python -m posejax.prepare first")
  # A child process: pycolmap must not share one with Pillow's PNG writer.
  with tempfile.TemporaryDirectory() as tmp:
    out = pathlib.Path(tmp) / "localize.json"
    subprocess.run([sys.executable, __file__, str(scene_dir), str(out)],
                   check=True)
    res = json.loads(out.read_text())
  acc = _accuracy(scene_dir, res["poses"])
  regs = _regressor_times(ctx.extra.get("regressors"))
  lines = [
      f"Accuracy on testA of the full map (against {acc['reference']}): "
      + (f"median {acc['median_position_m']:.3f} "
         f"{'m' if acc['metric'] else 'SfM units'} / "
         f"{acc['median_rotation_deg']:.2f}°, {acc['count']} of "
         f"{acc['registered_of']} frames localized."
         if acc.get("count") else "no frame localized."), "",
      f"Per query: SIFT extraction {res['sift_ms'] or 0:.0f} ms (constant), "
      "then:", "",
      "| map | 3D points | map MB | match ms | PnP ms | localized |",
      "|---|---|---|---|---|---|"]
  for r in res["rows"]:
    lines.append(f"| {r['map']} | {r['points']} | {r['map_mb']:.1f} | "
                 f"{r['match_ms']:.1f} | {r['pnp_ms']:.1f} | "
                 f"{r['registered']}/{r['queries']} |")
  if regs:
    lines += ["", "Regressors (flat in map size):", "",
              "| model | ms/image | model MB | testA median m / ° |",
              "|---|---|---|---|"]
    for k, v in regs.items():
      lines.append(f"| {k} | {v['inference_ms_per_image']:.2f} | "
                   f"{v['model_size_mb']:.1f} | {v['median_position_m']:.2f}"
                   f" / {v['median_rotation_deg']:.2f} |")
  data = {"accuracy": acc, "maps": res["rows"], "sift_ms": res["sift_ms"],
          "train_frames": res["train_frames"], "regressors": regs}
  return "\n".join(lines), data


if __name__ == "__main__":
  pathlib.Path(sys.argv[2]).write_text(json.dumps(_localize(sys.argv[1])))
