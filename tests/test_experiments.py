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
  assert md.split("\n\n")[2].startswith("In position the best is euler=1")
  assert "| euler=1 | 1.100 (1.000–1.200) |" in md
  assert (results / "w_ablation.png").stat().st_size > 10_000
  assert "![error against w](w_ablation.png)" in md
