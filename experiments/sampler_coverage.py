"""Synthesis that covers the place: the sampler chosen by testA and testC.

    python -m posejax.sweep experiments/sampler_coverage.py \
        --scene_dir data/stadium --preset demo --workdir_root runs \
        [--set seeds=0,1,2] [--set arms=demo,wide3k,wide6k]

The "path" sampler kept its photos within 1 m of the walk and +-15 deg of
the nearest train camera's heading (chosen on testA, which lies on the
walk); "wide3k", the demo preset's since this study, goes 3 m either side
and +-45 deg. Each arm is a synthesis of the same scene with other sampler
settings (synthesize --sampler, made here when missing); GoogLePose† trains
on each at the demo's 1000 steps and is scored on testA, testB, testC and,
with render and refine, on testA and testC. Retrieval against each arm's
photos is scored beside it: wider photos help a lookup too. A cell is the
median over the seeds with the min–max beside it.
"""

from __future__ import annotations

import functools
import pathlib
import subprocess
import sys

from posejax.eval import sweeps

NAME = "sampler_coverage"
# Arm -> the --sampler settings over the demo preset's (synth.sampler.
# PRESETS), which is "wide3k" since this study: "path" is the sampler
# before it, tuned on testA alone.
PATH = "margin_m=1,yaw_window_deg=15,pitch_jitter_deg=0,roll_jitter_deg=0"
ARMS = {"path": PATH, "wide3k": "", "wide6k": "num_photos=6000"}
SPLITS = ("testA", "testB", "testC", "testA+refine", "testC+refine")


def _arms(ctx) -> list[str]:
  arms = str(ctx.extra.get("arms", ",".join(ARMS))).split(",")
  unknown = [a for a in arms if a not in ARMS]
  if unknown:
    raise sweeps.SweepError(f"--set arms: unknown {unknown}; use {list(ARMS)}")
  return arms


def _synth_name(ctx, arm: str) -> str:
  return ctx.preset if not ARMS[arm] else arm


def _ensure_synthesis(ctx, arm: str) -> None:
  name = _synth_name(ctx, arm)
  if (pathlib.Path(ctx.scene_dir) / "synth" / name / "manifest.json").exists():
    return
  cmd = [sys.executable, "-m", "posejax.synthesize", "--scene_dir",
         str(ctx.scene_dir), "--preset", ctx.preset, "--name", name]
  if ARMS[arm]:
    cmd += ["--sampler", ARMS[arm]]
  subprocess.run(cmd, check=True)


def get_sweep(ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  spec = table.config_spec("googlepose_dagger", ctx.preset, ctx.scene_dir)
  points = []
  for arm in _arms(ctx):
    _ensure_synthesis(ctx, arm)
    points += [{"name": f"{arm}_seed{seed}", "config": spec, "eval":
                list(SPLITS), "overrides": {"synth_name": _synth_name(ctx, arm),
                                            "seed": seed}}
               for seed in sweeps.seeds(ctx)]
  return points


def _retrieval(ctx) -> dict:
  """{arm: {split: summary}} of retrieval on each arm's synthesized photos."""
  return _score(str(ctx.scene_dir), ctx.preset, str(ctx.workdir_root),
                tuple((arm, _synth_name(ctx, arm)) for arm in _arms(ctx)))


@functools.lru_cache(maxsize=None)
def _score(scene_dir: str, preset: str, root: str, arms: tuple) -> dict:
  # Once per sweep: report() and summarize() both need it (refining takes
  # minutes).
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  return {arm: table.score_retrieval(
      scene_dir, preset, pathlib.Path(root) / f"retrieval_{arm}", name,
      SPLITS)["retrieval_synth"] for arm, name in arms}


def _coverage(ctx, arm: str) -> str:
  from posejax.synth import coverage  # pylint: disable=g-import-not-at-top
  synth = pathlib.Path(ctx.scene_dir) / "synth" / _synth_name(ctx, arm)
  s = coverage.measure(synth, progress=False)["train"]
  return f"{s['count']} photos, coverage median {s['median']:.2f}"


def report(records, ctx):
  from posejax.eval import report as table  # pylint: disable=g-import-not-at-top
  results = sweeps.over_seeds(records)
  lookup = _retrieval(ctx)
  head = ["arm", "sampler", "photos"] + [s.replace("+refine", " refined")
                                         for s in SPLITS]
  lines = [f"Seeds {','.join(map(str, sweeps.seeds(ctx)))}; GoogLePose† "
           "median position (m) / rotation (°), each the median over the "
           "seeds with the (min–max); under it, retrieval on the arm's "
           "photos.", "", "| " + " | ".join(head) + " |",
           "|" + "---|" * len(head)]
  for arm in _arms(ctx):
    for who, row in (("GoogLePose†", results.get(arm, {})),
                     ("retrieval", lookup.get(arm, {}))):
      cells = [table.pose_cell(row.get(s)) for s in SPLITS]
      lines.append(f"| {arm} ({who}) | `{ARMS[arm] or 'preset'}` | "
                   f"{_coverage(ctx, arm)} | " + " | ".join(cells) + " |")
  lines += sweeps.unfinished(records)
  from posejax.eval import training_curves  # pylint: disable=g-import-not-at-top
  return "\n".join(lines + training_curves.sweep_curves(
      records, ctx.results_dir, NAME))


def summarize(records, ctx):
  return {"results": sweeps.over_seeds(records), "retrieval": _retrieval(ctx),
          "arms": {a: ARMS[a] for a in _arms(ctx)}}
