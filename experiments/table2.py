"""The paper's Table 2: the regressors on stadium's testsetA and testsetB,
and on testsetC (real photos off the capture path) where the scene has it,
each over seeds, beside the two retrieval baselines.

    python -m posejax.prepare --scene stadium --preset demo --out data/stadium
    python -m posejax.synthesize --scene_dir data/stadium --preset demo
    python -m posejax.sweep experiments/table2.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set seeds=0,1,2] \
        [--set models=posenet_star,googlepose,googlepose_dagger]

PoseNet* trains on the real train frames only, CaffePose / VGGPose /
GoogLePose on the synthesized photos, GoogLePose† on both (posejax.eval.report
holds the configs). Each is scored on testsetA (real held-out frames) and
testsetB (synthesized), and testsetC, and on testA and testC again with each
answer rendered and refined against the dense model (posejax.eval.refine),
retrieval's too. A row is the median over its seeds with
the min–max beside it; table2.json maps each row key to {testA, testB[,
testC]} aggregated summaries, and "per_seed" keeps every run's own.
"""

import functools
import pathlib

from posejax.eval import sweeps
from posejax.eval import report as table

NAME = "table2"
DEFAULT_SEEDS = "0,1,2"


def _seeds(ctx) -> list[int]:
  return sweeps.seeds(ctx, DEFAULT_SEEDS)


def _models(ctx) -> list[str]:
  keys = str(ctx.extra.get("models", ",".join(table.MODELS))).split(",")
  unknown = [k for k in keys if k not in table.MODELS]
  if unknown:
    raise ValueError(f"--set models: unknown {unknown}; use {list(table.MODELS)}")
  return keys


def _splits(scene_dir) -> list[str]:
  """testA, testB (and testC), then testA and testC with render and refine."""
  splits = table.scene_splits(scene_dir)
  return splits + table.refined_splits(splits)


def get_sweep(ctx):
  return [{"name": f"{key}_seed{seed}", "eval": _splits(ctx.scene_dir),
           "overrides": {"seed": seed},
           "config": table.config_spec(key, ctx.preset, ctx.scene_dir)}
          for key in _models(ctx) for seed in _seeds(ctx)]


def _key(record) -> str:
  return sweeps.point_of(record["name"])


def _per_seed(records) -> dict:
  out = {}
  for r in records:
    out.setdefault(_key(r), []).append(r["eval"])
  return out


@functools.lru_cache(maxsize=None)
def _retrieval(scene_dir: str, preset: str, workdir_root: str) -> dict:
  # Once per sweep: report() and summarize() both need the rows.
  return table.score_retrieval(scene_dir, preset, workdir_root,
                               splits=_splits(scene_dir))


def _results(records, ctx):
  results = table.aggregate_seeds(_per_seed(records))
  results.update(_retrieval(str(ctx.scene_dir), ctx.preset,
                            str(ctx.workdir_root)))
  return results


def _cdfs(records, ctx) -> list[str]:
  """Error CDFs of every finished run of the first seed per test set."""
  from posejax.eval import evaluation  # pylint: disable=g-import-not-at-top
  from posejax.eval import figures  # pylint: disable=g-import-not-at-top
  lines = []
  first = f"_seed{_seeds(ctx)[0]}"
  for split in table.scene_splits(ctx.scene_dir):
    curves = {}
    for r in records:
      path = pathlib.Path(r["workdir"]) / "eval" / f"{split}.csv"
      if r["name"].endswith(first) and split in r["eval"] and path.exists():
        f = evaluation.read_frames_csv(path)
        curves[table.label(_key(r))] = (f["position_error_m"],
                                        f["rotation_error_deg"])
    for key in table.RETRIEVAL:
      path = pathlib.Path(ctx.workdir_root) / key / "eval" / f"{split}.csv"
      if path.exists():
        f = evaluation.read_frames_csv(path)
        curves[table.label(key)] = (f["position_error_m"],
                                    f["rotation_error_deg"])
    if curves:
      out = pathlib.Path(ctx.results_dir) / f"{NAME}_cdf_{split}.png"
      figures.cdf_figure(out, curves, title=f"Table 2 rows on {split} "
                         f"(seed {_seeds(ctx)[0]})")
      lines += ["", f"![{split} error CDF]({out.name})"]
  return lines


def report(records, ctx):
  results = _results(records, ctx)
  ok, claim = table.must_show(results)
  failed = [f"{r['name']} ({r['status']})" for r in records
            if r["status"] != "ok"]
  lines = [f"Seeds {_seeds(ctx)}: each cell is the median over the seeds, "
           "(min–max) beside it.", "", table.table2_markdown(results), "",
           claim]
  splits = _splits(ctx.scene_dir)
  for s in splits:  # one paragraph each
    if s not in ("testA", "testB"):
      lines += ["", table.must_show(results, s)[1]]
  for s in splits:
    if s != "testB":
      lines += ["", table.beats_retrieval(results, s)]
  if failed:
    lines += ["", "Not finished: " + ", ".join(failed)]
  from posejax.eval import training_curves  # pylint: disable=g-import-not-at-top
  return "\n".join(lines + _cdfs(records, ctx)
                   + training_curves.sweep_curves(records, ctx.results_dir,
                                                  NAME))


def summarize(records, ctx):
  return {"results": _results(records, ctx), "per_seed": _per_seed(records)}
