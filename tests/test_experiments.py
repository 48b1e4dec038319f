"""Experiment files end to end through posejax.sweep, with stand-ins for
the trainer and the evaluator: every point over every seed, the median and
spread per point, the one-sentence answer, the figure."""

from __future__ import annotations

import json
import os
import pathlib
import sys
import textwrap

from posejax import sweep
from posejax.eval import sweeps

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from test_sweep import TRAIN  # pylint: disable=wrong-import-position

REPO = pathlib.Path(__file__).resolve().parents[1]
# Position best at w = 1 (1 + |log10 w|) and rotation best at large w, each
# moved by the seed: 0.1 per seed, so w = 1 against w = 30 is beyond the
# spread in position.
EVALUATE = textwrap.dedent("""
    import json, math, pathlib, sys
    args = sys.argv[1:]
    workdir = pathlib.Path(args[args.index("--workdir") + 1])
    over = json.loads((workdir / "config.json").read_text())
    seed = int(over["seed"])
    if "loss.w" in over:
      w = float(over["loss.w"].strip("()").split(",")[-1])
    elif "loss.beta" in over:
      w = float(over["loss.beta"]) / 500
    else:
      w = 2.0
    pos = 1 + abs(math.log10(w)) + 0.1 * seed
    rot = 2 / (1 + w) + 0.1 * seed
    (workdir / "eval").mkdir(exist_ok=True)
    for i, a in enumerate(args):
      if a == "--split":
        (workdir / "eval" / f"{args[i + 1]}.json").write_text(json.dumps(
            {"median_position_m": pos, "median_rotation_deg": rot}))
""")


def test_w_ablation_reports_medians_spread_answer_and_figure(tmp_path,
                                                              monkeypatch):
  mods = tmp_path / "mods"
  mods.mkdir()
  (mods / "fake_train.py").write_text(TRAIN)
  (mods / "fake_eval.py").write_text(EVALUATE)
  monkeypatch.setenv("PYTHONPATH", f"{mods}{os.pathsep}"
                     f"{os.environ.get('PYTHONPATH', '')}")
  results = tmp_path / "results"
  rc = sweep.main([str(REPO / "experiments" / "w_ablation.py"),
                   "--workdir_root", str(tmp_path / "runs"),
                   "--results_dir", str(results), "--preset", "tiny",
                   "--set", "w=0.1,1,30", "--set", "beta=500,5000",
                   "--train_module", "fake_train",
                   "--eval_module", "fake_eval"])
  assert rc == 0
  data = json.loads((results / "w_ablation.json").read_text())
  # 3 w + learned + 2 beta, 3 seeds each.
  assert len(data["runs"]) == 18
  cmd = next(r["train_command"] for r in data["runs"]
             if r["name"] == "euler=30_seed2")
  assert "--config.loss.w=(1.0, 1.0, 1.0, 30.0, 30.0, 30.0)" in cmd
  assert "--config.loss.units=raw" in cmd and "--config.seed=2" in cmd
  a = data["results"]["euler=1"]["testA"]
  assert a["median_position_m"] == 1.1  # the median seed's
  assert (a["median_position_m_min"], a["median_position_m_max"]) == (1.0, 1.2)
  assert set(data["results"]) == {"euler=0.1", "euler=1", "euler=30",
                                  "learned", "posenet=500", "posenet=5000"}
  answer = data["answer"]
  assert "In position the best is euler=1" in answer
  assert "the worst euler=30" in answer and "do not overlap" in answer
  assert "In rotation the best is euler=30" in answer
  md = (results / "w_ablation.md").read_text()
  assert md.split("\n\n")[3].startswith("In position the best is euler=1")
  assert "| euler=1 | 1.100 (1.000–1.200) |" in md
  assert (results / "w_ablation.png").stat().st_size > 10_000
  assert "![error against w](w_ablation.png)" in md


def test_robustness_reports_each_lighting_over_seeds(tmp_path):
  """Medians and spread per arm and lighting; the answer says an arm is
  better only where the seed ranges are apart."""
  exp = sweeps.load_experiment(REPO / "experiments" / "robustness.py")

  def run(arm, seed):
    # Without shaders, dusk is 1 m worse in position for every seed (apart);
    # rotation differs by less than the seeds' spread (overlapping).
    ev = {}
    for split in exp.SPLITS:
      dusk = "dusk" in split and arm == "without_shaders"
      ev[split] = {"median_position_m": 1.0 + dusk + 0.1 * seed,
                   "median_rotation_deg": 2.0 + 0.05 * dusk + 0.5 * seed}
    return {"name": f"{arm}_seed{seed}", "status": "ok", "eval": ev}

  records = [run(a, s) for a in exp.ARMS for s in range(3)]
  records.append({"name": "with_shaders_seed3", "status": "failed",
                  "eval": {}})
  ctx = sweeps.Context(results_dir=str(tmp_path), extra={"seeds": "0,1,2,3"})
  md = exp.report(records, ctx)
  answer = md.split("\n\n")[0]
  assert answer == exp.summarize(records, ctx)["answer"]
  assert answer.startswith("With the shaders against without, at overcast "
                           "1.1 against 1.1 m (ranges overlap) and ")
  assert answer.endswith("; at dusk 1.1 against 2.1 m (with shaders better, "
                         "ranges apart) and 2.5 against 2.55 deg (ranges "
                         "overlap).")
  assert ("| without_shaders | 1.10 (1.00–1.20) / 2.50 (2.00–3.00) |"
          in md)
  assert "Not finished: with_shaders_seed3 (failed)" in md
  assert (tmp_path / "robustness.png").stat().st_size > 10_000
  assert "![error per test lighting](robustness.png)" in md
  # An arm with no finished seed gives no answer rather than a wrong one.
  assert exp.answer(sweeps.over_seeds(records[:3])) == \
      "One arm did not finish: no answer."


def test_transfer_counts_steps_to_each_level_over_seeds(tmp_path):
  """Levels from the from-scratch runs' median final error; steps to reach
  them per seed, their median and range; a seed that never gets there
  leaves no median."""
  exp = sweeps.load_experiment(REPO / "experiments" / "transfer.py")

  def run(arm, seed, curve):
    workdir = tmp_path / f"{arm}_seed{seed}"
    workdir.mkdir()
    rows = [{"step": 100 * (i + 1), exp.KEY: m} for i, m in enumerate(curve)]
    (workdir / "metrics.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in rows))
    return {"name": workdir.name, "status": "ok", "workdir": str(workdir),
            "eval": {"testA": {"median_position_m": curve[-1],
                               "median_rotation_deg": 2.0 + seed}}}

  # From scratch ends at 1.0 m for every seed: the levels are 2, 1.5, 1.1 m.
  records = [run("from_scratch", s, [8, 4, 2, 1.5, 1.0]) for s in range(3)]
  records += [run("from_stadium", 0, [3, 1.9, 1.4, 1.0, 0.9]),
              run("from_stadium", 1, [1.9, 1.4, 1.05, 1.0, 0.8]),
              run("from_stadium", 2, [4, 3, 2.5, 2.2, 2.1])]
  res = exp.results(records)
  assert [m for _, m in exp.levels(records)] == [2.0, 1.5, 1.1]
  assert res["from_scratch"]["steps_to"]["x2"]["median"] == 300
  x2 = res["from_stadium"]["steps_to"]["x2"]
  assert x2["per_seed"] == [200, 100, None] and x2["median"] is None
  assert x2["min"] == 100
  md = exp.report(records, sweeps.Context(results_dir=str(tmp_path / "r")))
  assert md.startswith("Started from the stadium model, the courtyard "
                       "reaches the from-scratch final testA position error "
                       "times 2x in 2 of 3 seeds (first at 100) steps "
                       "against 300 (300–300) from scratch")
  assert "| from_scratch | 1.00 (1.00–1.00) | 3.00 (2.00–4.00) | 300 " in md
  assert (tmp_path / "r" / "transfer.png").stat().st_size > 10_000
  # Every stadium seed reaching a level gives its median and range.
  records[-1] = run("from_stadium", 3, [1.8, 1.2, 1.0, 1.0, 1.0])
  x15 = exp.results(records)["from_stadium"]["steps_to"]["x1.5"]
  assert (x15["median"], x15["min"], x15["max"]) == (200, 200, 300)


def test_pretrained_trains_effpose_for_fewer_steps_and_reports_them(tmp_path):
  exp = sweeps.load_experiment(REPO / "experiments" / "pretrained.py")
  ctx = sweeps.Context(scene_dir=str(tmp_path), results_dir=str(tmp_path),
                       extra={"seeds": "0,1", "synth_name": "wide",
                              "effpose_steps": "300"})
  points = exp.get_sweep(ctx)
  assert [p["name"] for p in points] == [
      "googlepose_dagger_seed0", "googlepose_dagger_seed1",
      "effpose_dagger_seed0", "effpose_dagger_seed1"]
  assert points[2]["config"].startswith("configs/effpose.py:")
  assert points[2]["overrides"] == {"synth_name": "wide", "total_steps": 300,
                                    "seed": 0}
  assert "total_steps" not in points[0]["overrides"]
  assert "testC+refine" in points[0]["eval"]
  records = [{"name": p["name"], "status": "ok", "overrides": p["overrides"],
              "train_s": 100.0 + 5 * i, "eval": {
                  s: {"median_position_m": 1.0 + i, "median_rotation_deg": 2.0}
                  for s in exp.SPLITS}} for i, p in enumerate(points)]
  md = exp.report(records, ctx)
  assert "| EffPose† (ImageNet) | 300 | 112 | 3.50 (3.00–4.00) / 2.00" in md


def test_sampler_coverage_trains_googlepose_dagger_on_each_arm(tmp_path):
  exp = sweeps.load_experiment(REPO / "experiments" / "sampler_coverage.py")
  for name in ("demo", "path"):  # made already: nothing is synthesized
    (tmp_path / "synth" / name).mkdir(parents=True)
    (tmp_path / "synth" / name / "manifest.json").write_text("{}")
  ctx = sweeps.Context(scene_dir=str(tmp_path),
                       extra={"seeds": "0", "arms": "path,wide3k"})
  points = exp.get_sweep(ctx)
  # The demo preset's own sampler is the "wide3k" arm.
  assert [(p["name"], p["overrides"]["synth_name"]) for p in points] == [
      ("path_seed0", "path"), ("wide3k_seed0", "demo")]
  assert all("real_fraction=0.5" in p["config"] for p in points)
