"""PoseNet* (Kendall et al. 2015), the paper's baseline, on real frames only.

GoogLeNet with a 2048-d FC per head regressing xyz + quaternion; loss
||x_hat - x|| + beta ||q_hat - q/|q||| per head, heads weighted 0.3 / 0.3 / 1.
learn_weights=true swaps beta for Kendall 2017's learned weighting.

Command:
  python -m posejax.train --config configs/posenet.py:preset=demo,scene_dir=data/x \
      --workdir runs/posenet
Result now (demo preset; experiments/results/table2.md, 3 seeds): testA
1.09 m / 1.38 deg, testC 6.54 m / 10.24 deg; with --refine 0.02 m /
0.07 deg and 0.04 m / 0.12 deg. Earlier results:
Result (demo preset, 1000 steps, the published layout with GoogLePose's
warm-up (peak 3e-3) and cosine decay, no CoordConv, position as 64
anchors plus an offset and the quaternion as 16), Table 2 over 3 seeds
on the 2026-12-22 fair-rate `make demo` scene (experiments/results/table2_2026-12-22_fair_rate.md): testA
median 0.85 m (0.78-0.91) / 1.40 deg (1.26-1.46), testB 6.24 m /
11.7 deg. At a peak of 1e-3, on the heading-anchors scene
(table2_2026-12-22_heading_anchors.md): 1.17 m (1.11-1.29) / 1.66 deg
(1.43-1.91), testB 7.35 m / 21.4 deg. With the
position anchors only, over 3 seeds (docs/training.md, "Position
anchors"): 1.14 m (1.07-1.15) / 1.45 deg, testB 7.40 m / 28.6 deg;
without any anchors 1.27 m (1.17-1.75) / 1.65 deg on the same scene.
Before the
anchors, on Table 2's scene of 2026-12-21
(experiments/results/table2_2026-12-21_planar.md): testA 1.09 m /
1.71 deg, testB 8.00 m / 26.96 deg; at a constant rate 1.47 m /
1.71 deg; at a constant rate with CoordConv 1.91 m / 1.85 deg. With norm=group (the GoogLePose
recipe) it was behind in both testA measures at the first pass
(docs/evaluation.md); single-seed A/Bs in docs/training.md.
"""

from configs import common
from posejax import configlib


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", beta=500.0,
                          learn_weights=False, norm="none")
  c = common.base_config(a.preset, a.scene_dir, "", "posenet")
  if a.norm not in ("none", "group") or (a.preset == "paper" and
                                         a.norm == "group"):
    raise configlib.ConfigError(
        f"norm {a.norm!r} at preset {a.preset}: use none, or group at a "
        "preset that trains from scratch (tiny, demo, gpu)")
  if a.preset != "paper" and a.norm == "none":
    # The stronger baseline, measured at the demo preset: on 178 real
    # frames GroupNorm memorized them (0.02 m on its batches; 2.35 m /
    # 1.49 deg on testA, docs/training.md), so the published layout stays.
    # It takes GoogLePose's schedule (base_config: warm-up, cosine decay):
    # over 3 seeds 1.09 m / 1.71 deg on testA against 1.47 m / 1.71 deg at
    # a constant rate (experiments/results/table2_2026-12-21_planar.md).
    # CoordConv gave it nothing (1.91 m / 1.85 deg at a constant rate,
    # within the spread), so it is off. norm=group gives it the whole GoogLePose recipe.
    c.model.norm, c.model.coords = "none", False
  c.data.real_fraction = 1.0
  c.loss.name, c.loss.kind = "posenet", "norm"
  c.loss.beta, c.loss.learn_weights = a.beta, a.learn_weights
  c.loss.aux_weights = {"aux1": 0.3, "aux2": 0.3}
  if a.preset == "paper":
    # Kendall 2015: base rate 1e-5, reduced by 90% every 80 epochs, batch 75.
    c.optim.base_lr, c.optim.decay_factor, c.optim.decay_epochs = 1e-5, 0.1, 80.0
    c.batch_size = 75
    c.optim.weight_decay = 2e-4
  return c
