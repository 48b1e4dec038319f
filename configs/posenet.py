"""PoseNet* (Kendall et al. 2015), the paper's baseline, on the real train
frames only: GoogLeNet with a 2048-d FC per head regressing xyz + quaternion,
loss ||x_hat - x|| + beta ||q_hat - q/|q||| per head, heads weighted
0.3 / 0.3 / 1; learn_weights=true swaps beta for Kendall 2017's learned
weighting.

  python -m posejax.train --config configs/posenet.py:preset=demo,scene_dir=SCENE \
      --workdir runs/posenet_star

Result (demo, the stadium, 3 seeds; experiments/results/table2.md):
testA 1.09 m / 1.38 deg, testC (off the path) 6.54 m / 10.24 deg.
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
  if a.preset != "paper":
    # The stronger baseline at the demo preset: on 178 real frames
    # GroupNorm memorized them (2.35 m / 1.49 deg on testA), so the
    # published layout stays, with GoogLePose's schedule (base_config:
    # warm-up, cosine decay; 1.09 m against 1.47 m at a constant rate over
    # 3 seeds). CoordConv gave it nothing within the spread, so it is off;
    # norm=group gives it the whole GoogLePose recipe, CoordConv included
    # (docs/training.md).
    c.model.norm, c.model.coords = a.norm, a.norm == "group"
  if a.preset == "demo":
    # GoogLePose's demo rate: testA 1.17 m / 1.66 deg at 1e-3, 0.87 m /
    # 1.45 deg at 3e-3 (medians over 3 seeds; docs/training.md,
    # "Learning rate").
    c.optim.base_lr = 3e-3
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
