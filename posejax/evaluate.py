"""Scores a trained run on a labelled split: `python -m posejax.evaluate`.

    python -m posejax.evaluate --workdir runs/x [--split testA|testB|testC|DIR:SPLIT]
    python -m posejax.evaluate --retrieval real|synth --scene_dir D
        [--synth_name N] --workdir runs/retrieval_real [--split ...]

`testA` is the real held-out frames (`<scene_dir>/shards`), `testC` the
real photos taken off the capture path (same shards; built-in places have
them, posejax.scene.procedural.queries), `testB` the synthesized test photos (`<scene_dir>/synth/<synth_name>`; a run trained
without synthesized photos, like PoseNet*, is scored on the preset's
synthesis), `train` the real train frames, and `DIR:SPLIT` any shard
directory (relative paths are tried against the scene dir too, so
`synth/dusk:testA` works). Writes `W/eval/<name>.json` (summary, timing,
model size) and `W/eval/<name>.csv` (one row per frame); with --step N they
go to `W/eval/step_N/` instead, so the final scores, which sweeps, the
demo report and the figures read from `W/eval/`, stay the final step's.
With --refine each prediction is rendered and refined against the dense
model (posejax.eval.refine) and scored as `eval/<split>_refined`.
With --retrieval the method is the nearest-neighbour baseline
(posejax.eval.retrieval) against the real train frames or the synthesized
train photos; W then only receives its config.json and eval/.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import re
import sys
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


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      prog="python -m posejax.evaluate", description=__doc__.split("\n")[0])
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--retrieval", choices=("real", "synth"),
                      help="score the nearest-neighbour baseline against "
                      "this database instead of a trained run")
  parser.add_argument("--scene_dir", help="with --retrieval: the scene")
  parser.add_argument("--synth_name", default="",
                      help="with --retrieval: synth/<name> (default: preset)")
  parser.add_argument("--preset", default="demo",
                      help="with --retrieval: the preset (testB's default)")
  parser.add_argument("--every", type=int, default=1,
                      help="with --retrieval: keep every k-th database image "
                      "(capture order), as config.data.real_every does")
  parser.add_argument("--split", action="append", default=None,
                      help="testA, testB, testC, train or DIR:SPLIT "
                      "(repeatable; "
                      "default testA)")
  parser.add_argument("--refine", action="store_true",
                      help="render and refine each prediction against the "
                      "dense model (posejax.eval.refine); scored as "
                      "eval/<split>_refined")
  parser.add_argument("--step", type=int, default=None,
                      help="checkpoint step (default: the latest); its "
                      "scores go to W/eval/step_N/")
  parser.add_argument("--batch_size", type=int, default=None,
                      help="default: the run's eval batch size")
  parser.add_argument("--latency_runs", type=int, default=0,
                      help="also time this many batch-1 calls (p50, p99)")
  parser.add_argument("--no_verify", action="store_true",
                      help="skip the shard images' checksums (sizes and the "
                      "pose and name arrays' checksums are always checked)")
  args = parser.parse_args(argv)
  workdir = pathlib.Path(args.workdir)
  from posejax.training import inference  # pylint: disable=g-import-not-at-top
  from posejax.eval import retrieval  # pylint: disable=g-import-not-at-top
  try:
    if args.retrieval:
      if not args.scene_dir:
        parser.error("--retrieval needs --scene_dir")
      predictor = retrieval.Predictor(args.scene_dir, args.retrieval,
                                      args.synth_name, args.preset,
                                      every=args.every)
      predictor.write_config(workdir)
    elif args.every != 1:
      parser.error("--every thins a retrieval database; a trained run's "
                   "frames are set by its config.data.real_every")
    else:
      predictor = inference.load_workdir(workdir, step=args.step)
    if args.refine:
      from posejax.eval import refine  # pylint: disable=g-import-not-at-top
      predictor = refine.Refiner(predictor)
  except (inference.WorkdirError, retrieval.RetrievalError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  for spec in args.split or ["testA"]:
    try:
      summary = evaluate(predictor, workdir, spec, args.batch_size,
                         args.latency_runs, verify=not args.no_verify,
                         out_dir=eval_dir(workdir, args.step))
    except (EvalError, shards.ShardError, ValueError) as e:
      print(f"error: {workdir}: split {spec}: {e}", file=sys.stderr)
      return 2
    except OSError as e:  # a read-only or full workdir
      print(f"error: {atomic.describe(e)}", file=sys.stderr)
      return 2
    print(format_summary(summary))
  return 0


if __name__ == "__main__":
  sys.exit(main())
