"""The paper's Table 2: five regressors on stadium's testsetA and testsetB.

    python -m posejax.prepare --scene stadium --preset demo --out data/stadium
    python -m posejax.synthesize --scene_dir data/stadium --preset demo
    python -m posejax.sweep experiments/table2.py --scene_dir data/stadium \
        --preset demo --workdir_root runs

PoseNet* trains on the real train frames only, CaffePose / VGGPose /
GoogLePose on the synthesized photos, GoogLePose† on both (posejax.report
holds the configs). Each is scored on testsetA (real held-out frames) and
testsetB (synthesized). table2.json maps each row key to {testA, testB}
evaluate summaries.
"""

import pathlib

from posejax import report as table

NAME = "table2"


def get_sweep(ctx):
  return [{"name": key, "eval": ["testA", "testB"],
           "config": table.config_spec(key, ctx.preset, ctx.scene_dir)}
          for key in table.MODELS]


def _results(records):
  return {r["name"]: r["eval"] for r in records if r["eval"]}


def _cdfs(records, ctx) -> list[str]:
  """Error CDFs of every finished row per test set, next to the table."""
  from posejax import evaluate, figures  # pylint: disable=g-import-not-at-top,g-multiple-import
  lines = []
  for split in ("testA", "testB"):
    curves = {}
    for r in records:
      path = pathlib.Path(r["workdir"]) / "eval" / f"{split}.csv"
      if split in r["eval"] and path.exists():
        f = evaluate.read_frames_csv(path)
        curves[table.MODELS[r["name"]][0]] = (f["position_error_m"],
                                             f["rotation_error_deg"])
    if curves:
      out = pathlib.Path(ctx.results_dir) / f"{NAME}_cdf_{split}.png"
      figures.cdf_figure(out, curves, title=f"Table 2 rows on {split}")
      lines += ["", f"![{split} error CDF]({out.name})"]
  return lines


def report(records, ctx):
  ok, claim = table.must_show(_results(records))
  failed = [f"{r['name']} ({r['status']})" for r in records
            if r["status"] != "ok"]
  lines = [table.table2_markdown(_results(records)), "", claim]
  if failed:
    lines += ["", "Not finished: " + ", ".join(failed)]
  return "\n".join(lines + _cdfs(records, ctx))


def summarize(records, ctx):
  return _results(records)
