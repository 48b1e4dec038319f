"""Sweeps: expansion, skipping finished runs, failures, the results table.

The orchestration is tested with stand-in train/evaluate programs (real
subprocesses that write what the real ones write) so it runs in seconds;
tests/test_evaluate.py covers the real trainer end to end.
"""

import dataclasses
import json
import os
import textwrap

import pytest

from posejax import sweep
from posejax.eval import runner
from posejax.eval import sweeps

TRAIN = textwrap.dedent("""
    import json, pathlib, sys
    args = sys.argv[1:]
    workdir = pathlib.Path(args[args.index("--workdir") + 1])
    over = dict(a[len("--config."):].split("=", 1) for a in args
                if a.startswith("--config."))
    workdir.mkdir(parents=True, exist_ok=True)
    with open(workdir.parent / "train_calls.txt", "a") as f:
      f.write(workdir.name + "\\n")
    if over.get("fail") == "true":
      sys.exit(3)
    (workdir / "config.json").write_text(json.dumps(over))
""")
EVALUATE = textwrap.dedent("""
    import json, pathlib, sys
    args = sys.argv[1:]
    workdir = pathlib.Path(args[args.index("--workdir") + 1])
    over = json.loads((workdir / "config.json").read_text())
    w = float(over.get("loss.w", 1))
    (workdir / "eval").mkdir(exist_ok=True)
    for i, a in enumerate(args):
      if a == "--split":
        (workdir / "eval" / f"{args[i + 1]}.json").write_text(json.dumps(
            {"median_position_m": w, "median_rotation_deg": 2 * w}))
""")


def test_product_zip_and_names():
  pts = sweeps.product(sweeps.sweep("a", [1, 2]),
                       sweeps.sweep("b", ["x", "y"]))
  assert pts == [{"a": 1, "b": "x"}, {"a": 1, "b": "y"}, {"a": 2, "b": "x"},
                 {"a": 2, "b": "y"}]
  assert sweeps.zipit(sweeps.sweep("a", [1, 2]), sweeps.sweep("b", [3, 4])) == [
      {"a": 1, "b": 3}, {"a": 2, "b": 4}]
  with pytest.raises(sweeps.SweepError, match="one length"):
    sweeps.zipit(sweeps.sweep("a", [1, 2]), sweeps.sweep("b", [3]))
  assert sweeps.point_name({"loss.w_rot": 0.3, "model.name": "x/y"}) == \
      "w_rot=0.3,name=x_y"
  with pytest.raises(sweeps.SweepError, match="named"):
    sweeps.normalize([{"config": "c", "name": "a"},
                      {"config": "c", "name": "a"}], "e.py")


@pytest.fixture
def stand_ins(tmp_path, monkeypatch):
  mods = tmp_path / "mods"
  mods.mkdir()
  (mods / "fake_train.py").write_text(TRAIN)
  (mods / "fake_eval.py").write_text(EVALUATE)
  monkeypatch.setenv("PYTHONPATH", f"{mods}{os.pathsep}"
                     f"{os.environ.get('PYTHONPATH', '')}")
  exp = tmp_path / "exp.py"
  exp.write_text(textwrap.dedent("""
      from posejax.eval import sweeps
      def get_sweep(ctx):
        return [{"config": "configs/x.py:preset=" + ctx.preset,
                 "overrides": o, "eval": ["testA", "testB"]}
                for o in sweeps.sweep("loss.w", [0.5, 2.0])]
  """))
  return tmp_path, exp


def _main(tmp_path, exp, *extra):
  return sweep.main([str(exp), "--workdir_root", str(tmp_path / "runs"),
                     "--results_dir", str(tmp_path / "results"),
                     "--preset", "tiny", "--train_module", "fake_train",
                     "--eval_module", "fake_eval", *extra])


def test_sweep_runs_collects_and_skips_finished(stand_ins, capsys):
  tmp_path, exp = stand_ins
  assert _main(tmp_path, exp) == 0
  data = json.loads((tmp_path / "results" / "exp.json").read_text())
  runs = {r["name"]: r for r in data["runs"]}
  assert set(runs) == {"w=0.5", "w=2.0"}
  assert runs["w=2.0"]["eval"]["testB"]["median_rotation_deg"] == 4.0
  assert "--config.loss.w=0.5" in runs["w=0.5"]["train_command"]
  md = (tmp_path / "results" / "exp.md").read_text()
  assert "| w=0.5 | testA | 0.500 | 1.00 |" in md
  assert "fake_train" in md  # the commands that made it
  calls = tmp_path / "runs" / "exp" / "train_calls.txt"
  assert sorted(calls.read_text().split()) == ["w=0.5", "w=2.0"]
  out = capsys.readouterr().out
  assert "[1/2]" in out and "1 done, 1 left, ETA" in out
  assert "2 done, 0 left" in out
  # A second invocation trains nothing and re-evaluates nothing.
  evals = tmp_path / "runs" / "exp" / "w=0.5" / "eval" / "testA.json"
  mtime = evals.stat().st_mtime_ns
  assert _main(tmp_path, exp) == 0
  assert len(calls.read_text().split()) == 2
  assert evals.stat().st_mtime_ns == mtime
  assert "ETA" not in capsys.readouterr().out  # nothing trained: no guess


def test_progress_counts_points_and_guesses_from_the_trained_ones():
  assert runner.progress(2, 6, 2, 600.0) == " | 2 done, 4 left, ETA 20 min"
  assert runner.progress(2, 6, 2, 600.0, parallel=2).endswith("ETA 10 min")
  assert runner.progress(3, 6, 0, 5.0) == " | 3 done, 3 left"
  assert runner.progress(6, 6, 6, 60.0) == " | 6 done, 0 left"


def test_failed_run_is_reported_and_others_finish(stand_ins, capsys):
  tmp_path, _ = stand_ins
  exp = tmp_path / "exp2.py"
  exp.write_text(textwrap.dedent("""
      def get_sweep(ctx):
        return [{"config": "c.py", "name": "good", "overrides": {}},
                {"config": "c.py", "name": "bad",
                 "overrides": {"fail": True}}]
  """))
  assert _main(tmp_path, exp, "--parallel", "2") == 1
  err = capsys.readouterr().err
  assert "1 run(s) failed: bad" in err
  data = json.loads((tmp_path / "results" / "exp2.json").read_text())
  status = {r["name"]: r["status"] for r in data["runs"]}
  assert status == {"good": "ok", "bad": "train_failed"}
  # The failed run is retried next time; the good one is not retrained.
  assert _main(tmp_path, exp) == 1
  calls = (tmp_path / "runs" / "exp2" / "train_calls.txt").read_text().split()
  assert sorted(calls) == ["bad", "bad", "good"]


def test_bad_experiment_file(tmp_path, capsys):
  exp = tmp_path / "nothing.py"
  exp.write_text("X = 1\n")
  assert sweep.main([str(exp), "--results_dir", str(tmp_path)]) == 2
  assert "defines neither" in capsys.readouterr().err
  assert sweep.main([str(tmp_path / "missing.py")]) == 2


def test_dry_run_prints_commands(stand_ins, capsys):
  tmp_path, exp = stand_ins
  assert _main(tmp_path, exp, "--dry_run") == 0
  out = capsys.readouterr().out
  assert "python -m fake_train --config" in out
  assert not (tmp_path / "runs" / "exp").exists()


def test_scaling_prefixes_are_whole_shards_without_copies(tmp_path):
  import numpy as np
  from posejax import shards
  exp = sweeps.load_experiment("experiments/scaling.py")
  src = tmp_path / "scene" / "synth" / "tiny"
  poses = np.zeros((10, 10), np.float32)
  poses[:, 3] = 1
  for i in range(3):  # 3 shards of 10 photos, distinguishable by pose x
    shards.write_shard(src, "train", i, np.full((10, 4, 4, 3), i, np.uint8),
                       poses + np.array([i] + [0] * 9), [f"p{i}_{j}" for j in range(10)])
  shards.write_manifest(src, {"train": 3}, {"image_size": 4})
  name, n = exp.make_prefix(src, 25)
  assert (name, n) == ("scale_20", 20)
  prefix = shards.ShardedSplit(src.parent / name, "train", verify=True)
  assert len(prefix) == 20 and prefix[19]["name"] == "p1_9"
  assert (src.parent / name / "train" / "00000.images.npy").is_symlink()
  ctx = sweeps.Context(preset="tiny", scene_dir=str(tmp_path / "scene"),
                       extra={"sizes": "5,20,30", "seeds": "0,1"})
  points = exp.get_sweep(ctx)
  # tiny trains 30 steps on its 30 photos: the grown budget is N steps, and
  # at N = 30 it is the fixed one, trained once.
  assert [p["name"] for p in points] == [
      "n=10_steps=30_seed0", "n=10_steps=30_seed1",
      "n=10_steps=10_seed0", "n=10_steps=10_seed1",
      "n=20_steps=30_seed0", "n=20_steps=30_seed1",
      "n=20_steps=20_seed0", "n=20_steps=20_seed1",
      "n=30_steps=30_seed0", "n=30_steps=30_seed1"]
  assert points[2]["overrides"] == {"synth_name": "scale_10",
                                    "total_steps": 10, "seed": 0}
  assert points[0]["eval"] == ["testA", "synth/tiny:testB"]
  records = []
  for p in points:
    n, steps = exp._parse(p["name"])  # pylint: disable=protected-access
    err = {"median_position_m": 10.0 / n * (1 + 0.1 * p["overrides"]["seed"]),
           "median_rotation_deg": 5.0 - 0.01 * steps}
    records.append({"name": p["name"], "status": "ok",
                    "eval": {"testA": err, "synth/tiny:testB": err}})
  results = exp.aggregate(records, ctx)
  assert list(results["fixed"]) == [10, 20, 30]
  assert results["grow"][30] == results["fixed"][30]
  assert results["grow"][10]["steps"] == 10
  assert abs(exp.slope(results["fixed"]) + 1.0) < 1e-6  # error ~ 1 / N
  md = exp.report(records, dataclasses.replace(
      ctx, results_dir=str(tmp_path / "r")))
  assert md.startswith("More photos, at the fixed budget, 10 to 30 photos "
                       "take testA from 1.05 m / 4.70 deg to 0.35 m / 4.70 "
                       "deg (log-log slope -1.00 in position; seed ranges "
                       "apart)")
  assert "| grow | 10 | 10 | 1.05 (1.00–1.10) | 4.90 (4.90–4.90) |" in md
  assert (tmp_path / "r" / "scaling.png").stat().st_size > 10_000
  with pytest.raises(sweeps.SweepError, match="budgets"):
    exp.get_sweep(dataclasses.replace(ctx, extra={"budgets": "double"}))


def test_sparse_real_thins_both_methods_and_reports_the_ratio_per_k(tmp_path):
  import numpy as np
  from posejax import geometry
  from posejax import shards
  exp = sweeps.load_experiment("experiments/sparse_real.py")
  rng = np.random.default_rng(0)
  scene = tmp_path / "scene"
  rows = geometry.label_from_pose(geometry.random_rotations(12, rng),
                                  rng.normal(size=(12, 3)))
  images = rng.uniform(0, 255, (12, 40, 40, 3)).astype(np.uint8)
  names = [f"frame_{i:06d}" for i in range(12)]
  for root, split in ((scene / "shards", "train"), (scene / "shards", "testA"),
                      (scene / "synth" / "tiny", "train")):
    shards.write_shard(root, split, 0, images, rows, names)
  shards.write_manifest(scene / "shards", {"train": 1, "testA": 1},
                        {"image_size": 40})
  shards.write_manifest(scene / "synth" / "tiny", {"train": 1},
                        {"image_size": 40})
  ctx = sweeps.Context(preset="tiny", scene_dir=str(scene),
                       workdir_root=str(tmp_path / "runs"),
                       results_dir=str(tmp_path / "r"),
                       extra={"every": "1,4", "seeds": "0,1"})
  points = exp.get_sweep(ctx)
  assert [p["name"] for p in points][:3] == [
      "posenet_star_every=1_seed0", "posenet_star_every=1_seed1",
      "googlepose_dagger_every=1_seed0"]
  assert len(points) == 8
  assert points[-1]["overrides"] == {"data.real_every": 4, "seed": 1}
  assert points[-1]["config"].startswith("configs/googlepose.py:")
  records = []
  for p in points:  # PoseNet* loses 3x its error as k grows 1 -> 4
    k, seed = p["overrides"]["data.real_every"], p["overrides"]["seed"]
    base = (1.0 if p["name"].startswith("posenet") else 0.5) * (
        k if p["name"].startswith("posenet") else 1)
    err = {"median_position_m": base + 0.01 * seed,
           "median_rotation_deg": 2 * base + 0.01 * seed}
    records.append({"name": p["name"], "status": "ok", "workdir":
                    str(tmp_path / "none"), "eval": {"testA": err,
                                                     "testB": err}})
  res = exp.results(records, ctx)
  assert res["every"][4]["frames"] == 3  # frames 0, 4, 8 of 12
  assert res["every"][4]["ratio"]["position"] == pytest.approx(4.005 / 0.505)
  assert res["every"][4]["ratio"]["position_apart"]
  # Thinning leaves retrieval only the kept frames: a query between them
  # no longer finds itself.
  assert res["every"][1]["retrieval_real"]["median_position_m"] < 1e-6
  assert res["every"][4]["retrieval_real"]["median_position_m"] > 0.1
  md = exp.report(records, ctx)
  assert md.startswith("On testA, with 12 real frames (every 1) PoseNet*'s "
                       "median error is 1.99x GoogLePose†'s in position and "
                       "2.00x in rotation (seed ranges apart in position and "
                       "rotation)")
  assert "| 3 (every 4) | **ratio** | **7.93x** |" in md
  assert (tmp_path / "r" / "sparse_real.png").stat().st_size > 10_000
  with pytest.raises(sweeps.SweepError, match="k must be"):
    exp.get_sweep(dataclasses.replace(ctx, extra={"every": "0"}))


def test_results_name_the_scene_and_runs_by_role(tmp_path):
  """The Made-by line and every run's command say SCENE and RUNS, not this
  machine's paths, and the results say what machine made them."""
  import json
  scene, runs = tmp_path / "scene", tmp_path / "runs"
  ctx = sweeps.Context(preset="tiny", scene_dir=str(scene),
                       workdir_root=str(runs), results_dir=str(tmp_path / "r"))
  command = (f"python -m posejax.sweep experiments/x.py --scene_dir {scene} "
             f"--workdir_root {runs}")
  data = {"runs": [{"train_command": (
      f"python -m posejax.train --config c.py:scene_dir={scene} "
      f"--workdir {runs}/x/a"), "eval_commands": [
          f"python -m posejax.evaluate --workdir {runs}/x/a"]}]}
  md, js = sweeps.write_results("x", "body", data, ctx, command)
  text = md.read_text()
  assert str(tmp_path) not in text, text
  assert ("Made by `python -m posejax.sweep experiments/x.py --scene_dir "
          "SCENE --workdir_root RUNS`") in text
  assert "scene_dir=SCENE --workdir RUNS/x/a" in text
  assert f"Machine: {sweeps.machine()}." in text
  record = json.loads(js.read_text())
  assert record["command"].endswith("--scene_dir SCENE --workdir_root RUNS")
  assert record["context"]["scene_dir"] == "SCENE"
  assert record["runs"][0]["eval_commands"] == [
      "python -m posejax.evaluate --workdir RUNS/x/a"]
  # A path that only starts like the scene's is another path, and a root of
  # "/" or "." names nothing.
  assert sweeps.by_role(f"{scene}2 {scene}/a", ctx) == f"{scene}2 SCENE/a"
  odd = sweeps.Context(scene_dir="/", workdir_root=".")
  assert sweeps.by_role("--workdir /tmp/a ./b", odd) == "--workdir /tmp/a ./b"
