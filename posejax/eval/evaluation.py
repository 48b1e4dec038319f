"""Scoring a predictor on a labelled split, and the files the scores go to.

What `python -m posejax.evaluate` runs, kept apart from its command line so
that the stages after it (the demo report, sweeps, ensembles, figures,
off-path tables) read and write the same files without importing a
command: split specs (`testA`, `testB`, `testC`, `train`, `DIR:SPLIT`) and
the eval/ file stem each is written to, batched prediction with its timing,
`W/eval/<name>.json` (summary) and `W/eval/<name>.csv` (one row per frame),
and the one-line summary the command prints.
"""

from __future__ import annotations

import csv
import pathlib
import re
import time

import numpy as np
import tqdm

from posejax import atomic
from posejax import geometry
from posejax import shards
from posejax.eval import metrics
from posejax.scene import scene_dir as sd


class EvalError(ValueError):
  """A workdir or split that cannot be evaluated."""


def default_synth_name(config) -> str:
  return sd.synth_name(str(config.get("synth_name", "") or ""),
                       str(config.get("preset", "demo")))


def eval_name(spec: str) -> str:
  """The file stem under eval/ that split spec `spec` is written to."""
  if ":" not in spec:
    return spec
  root, split = spec.rsplit(":", 1)
  return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{pathlib.Path(root).name}-{split}")


def resolve_split(config, spec: str) -> tuple[pathlib.Path, str, str]:
  """Split spec -> (shard dir, split inside it, eval name)."""
  scene_dir = pathlib.Path(str(config.scene_dir))
  if spec in ("testA", "testC", "train"):
    return scene_dir / "shards", spec, spec
  if spec == "testB":
    return scene_dir / "synth" / default_synth_name(config), "testB", "testB"
  if ":" not in spec:
    raise EvalError(f"split {spec!r}: use testA, testB, testC, train or "
                    "DIR:SPLIT")
  root, split = spec.rsplit(":", 1)
  path = pathlib.Path(root)
  if not path.exists() and not path.is_absolute() and (scene_dir / path).exists():
    path = scene_dir / path
  return path, split, eval_name(spec)


def load_split(config, spec: str, verify: bool = False
               ) -> tuple[shards.ShardedSplit, str]:
  root, split, name = resolve_split(config, spec)
  try:
    return shards.ShardedSplit(root, split, verify=verify), name
  except shards.ShardError as e:
    raise EvalError(str(e)) from None


def predict_split(predictor, data: shards.ShardedSplit, batch_size: int = 32,
                  progress: bool = True) -> tuple[np.ndarray, dict]:
  """Runs `predictor` over a split in batches.

  Returns ([N, 10] predicted label rows, timing). The first batch pays for
  compilation, so the per-image time is measured on the batches after it
  (or on a second pass over the only batch).
  """
  n = len(data)
  starts = list(range(0, n, batch_size))
  preds, timed_s, timed_n = [], 0.0, 0
  for k, start in enumerate(tqdm.tqdm(starts, desc=f"predict {data.split}",
                                      unit="batch", disable=not progress)):
    images = np.stack([data[i]["image"] for i in range(start,
                                                       min(n, start + batch_size))])
    t0 = time.perf_counter()
    out = np.asarray(predictor(images))
    dt = time.perf_counter() - t0
    if out.shape != (len(images), len(geometry.LABEL_COLUMNS)):
      raise EvalError(f"predictor returned {out.shape} for {len(images)} "
                      f"images; expected [{len(images)}, 10] label rows")
    preds.append(out)
    if k > 0:
      timed_s, timed_n = timed_s + dt, timed_n + len(images)
  if timed_n == 0:  # a single batch: time it again, now compiled
    t0 = time.perf_counter()
    np.asarray(predictor(images))
    timed_s, timed_n = time.perf_counter() - t0, len(images)
  return np.concatenate(preds), {
      "inference_ms_per_image": 1000.0 * timed_s / timed_n,
      "batch_size": batch_size, "timed_images": timed_n}


def latency_ms(predictor, image: np.ndarray, runs: int) -> dict:
  """Batch-1 latency percentiles over `runs` calls after one warm-up."""
  batch = image[None]
  np.asarray(predictor(batch))
  times = []
  for _ in range(runs):
    t0 = time.perf_counter()
    np.asarray(predictor(batch))
    times.append(1000.0 * (time.perf_counter() - t0))
  return {"latency_p50_ms": float(np.percentile(times, 50)),
          "latency_p99_ms": float(np.percentile(times, 99)),
          "latency_runs": runs}


def write_frames_csv(path: pathlib.Path, names, pred, true, pos_err, rot_err):
  cols = geometry.LABEL_COLUMNS
  with atomic.writing(path, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["name", "position_error_m", "rotation_error_deg"] +
               [f"pred_{c}" for c in cols] + [f"true_{c}" for c in cols])
    for i, name in enumerate(names):
      w.writerow([name, f"{pos_err[i]:.6g}", f"{rot_err[i]:.6g}"] +
                 [f"{v:.9g}" for v in pred[i]] + [f"{v:.9g}" for v in true[i]])


def read_frames_csv(path) -> dict[str, np.ndarray]:
  """A per-frame CSV back as arrays: names, errors, pred and true rows."""
  with open(path, newline="") as f:
    rows = list(csv.reader(f))
  if not rows or rows[0][:3] != ["name", "position_error_m",
                                 "rotation_error_deg"]:
    raise EvalError(f"{path}: not a per-frame evaluation CSV")
  body = np.asarray([[float(v) for v in r[1:]] for r in rows[1:]],
                    np.float64).reshape(-1, 22)
  return {"names": [r[0] for r in rows[1:]], "position_error_m": body[:, 0],
          "rotation_error_deg": body[:, 1], "pred": body[:, 2:12],
          "true": body[:, 12:22]}


def eval_dir(workdir, step: int | None = None) -> pathlib.Path:
  """Where a run's scores go: `W/eval/`, or `W/eval/step_N/` for an
  explicitly chosen checkpoint, which must not pass for the final one."""
  out = pathlib.Path(workdir) / "eval"
  return out if step is None else out / f"step_{step}"


def evaluate(predictor, workdir, spec: str = "testA",
             batch_size: int | None = None, latency_runs: int = 0,
             progress: bool = True, verify: bool = True,
             out_dir=None) -> dict:
  """Scores `predictor` on split `spec`; writes and returns the summary.

  verify: check the images' checksums too (a few ms per MB; a flipped byte
  in a test image changed the score without a word). Sizes and the pose
  and name arrays' checksums are always checked.

  batch_size defaults to the predictor's own (it pads every call to it, so a
  smaller one only wastes work). out_dir defaults to `eval_dir(workdir)`.
  """
  workdir = pathlib.Path(workdir)
  batch_size = batch_size or int(getattr(predictor, "batch_size", 32))
  config = predictor.config
  data, name = load_split(config, spec, verify)
  # A posejax.eval.refine.Refiner scores under its own name, beside the
  # predictor it wraps.
  name += getattr(predictor, "eval_suffix", "")
  if hasattr(predictor, "stats"):
    predictor.stats.clear()
  pred, timing = predict_split(predictor, data, batch_size, progress)
  bad = ~np.all(np.isfinite(pred), axis=1)
  if bad.any():  # a damaged model: no score, and nothing written
    raise EvalError(f"{workdir}: the model at step "
                    f"{getattr(predictor, 'step', None)} gives non-finite "
                    f"poses for {int(bad.sum())} of {len(pred)} {spec} "
                    "frames; its checkpoint is damaged or the run diverged")
  true = data.all_poses().astype(np.float64)
  pos_err, rot_err = metrics.errors(pred, true)
  num_params = int(getattr(predictor, "num_params", 0))
  summary = {
      **metrics.summarize(pos_err, rot_err),
      **metrics.summarize_angles(pred, true), **timing,
      "split": spec, "shard_dir": str(data.root), "shard_split": data.split,
      "image_size": list(data.image_shape),
      "model": str(config.model.name), "preset": str(config.get("preset", "")),
      "step": getattr(predictor, "step", None),
      "num_params": num_params, "model_size_mb": num_params * 4 / 2**20,
  }
  if hasattr(predictor, "summary"):
    summary["refine"] = predictor.summary()
  if latency_runs:
    summary.update(latency_ms(predictor, data[0]["image"], latency_runs))
  out_dir = pathlib.Path(out_dir) if out_dir else eval_dir(workdir)
  out_dir.mkdir(parents=True, exist_ok=True)
  write_frames_csv(out_dir / f"{name}.csv", data.all_names(), pred, true,
                   pos_err, rot_err)
  shards.write_json_atomic(out_dir / f"{name}.json", summary)
  return summary


def format_summary(s: dict) -> str:
  recalls = ", ".join(f"{m:g}m/{d:g}deg {100 * s[metrics.recall_key(m, d)]:.1f}%"
                      for m, d in metrics.THRESHOLDS)
  return (f"{s['split']} ({s['count']} frames): median {s['median_position_m']:.3f} m"
          f" / {s['median_rotation_deg']:.2f} deg, mean "
          f"{s['mean_position_m']:.3f} m / {s['mean_rotation_deg']:.2f} deg; "
          f"recall {recalls}; median |error| pitch "
          f"{s['median_abs_pitch_deg']:.2f}, yaw {s['median_abs_yaw_deg']:.2f}, "
          f"roll {s['median_abs_roll_deg']:.2f} deg; "
          f"{s['inference_ms_per_image']:.2f} ms/image, "
          f"{s['model_size_mb']:.1f} MB")
