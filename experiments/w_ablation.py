"""The loss weight w on the orientation dimensions: 0.1, 0.3, 1, 3, 10, and
learned (homoscedastic) weighting, GoogLePose on stadium.

    python -m posejax.sweep experiments/w_ablation.py --scene_dir data/stadium \
        --preset demo --workdir_root runs

The paper's loss is ||w ⊙ (P̂ − P)||₂ over [x, y, z, pitch, yaw, roll]
(metres, degrees) with w = 1; here w = (1, 1, 1, a, a, a) for each a, and
one run learns the balance instead (Kendall & Cipolla 2017: per-group
log-variances s, loss e^{-s} L + s).
"""

from posejax import sweep

NAME = "w_ablation"
W_FIELD = "loss.w"            # the 6-vector of per-dimension weights
LEARNED_FIELD = "loss.learn_weights"
ANGLE_WEIGHTS = (0.1, 0.3, 1.0, 3.0, 10.0)


def get_sweep(ctx):
  from posejax import report as table  # pylint: disable=g-import-not-at-top
  spec = table.config_spec("googlepose", ctx.preset, ctx.scene_dir)
  points = [{"name": f"w_rot={a:g}", "config": spec, "eval": ["testA", "testB"],
             "overrides": {W_FIELD: (1.0, 1.0, 1.0, a, a, a)}}
            for a in ANGLE_WEIGHTS]
  points.append({"name": "learned", "config": spec, "eval": ["testA", "testB"],
                 "overrides": {LEARNED_FIELD: True}})
  return points


def report(records, ctx):
  return sweep.default_report(records, ctx)
