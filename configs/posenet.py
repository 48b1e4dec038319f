"""PoseNet* (Kendall et al. 2015), the paper's baseline, on real frames only.

GoogLeNet with a 2048-d FC per head regressing xyz + quaternion; loss
||x_hat - x|| + beta ||q_hat - q/|q||| per head, heads weighted 0.3 / 0.3 / 1.
learn_weights=true swaps beta for Kendall 2017's learned weighting.

Command:
  python -m posejax.train --config configs/posenet.py:preset=demo,scene_dir=data/x \
      --workdir runs/posenet
Result (demo preset, 1000 steps, the published layout at a constant
rate, CoordConv on), Table 2 over 3 seeds (experiments/results/table2.md):
testA median 1.91 m / 1.85 deg, testB 7.93 m / 22.86 deg; with
--config.model.coords=False 1.47 m / 1.71 deg, within the spread. With
norm=group (the GoogLePose recipe) it was behind in both testA measures
at the first pass (docs/evaluation.md); single-seed A/Bs in
docs/training.md.
"""

from configs import common
from posejax import configlib


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", beta=500.0,
                          learn_weights=False, norm="none")
  c = common.base_config(a.preset, a.scene_dir, "", "posenet")
  if a.preset != "paper" and a.norm == "none":
    # Measured the stronger baseline at the demo preset (docs/training.md):
    # on 178 real frames GroupNorm with a cosine decay memorized them
    # (0.02 m on its batches) and scored 2.35 m / 1.49 deg on testA, the
    # published layout at a constant rate 1.33 m / 1.54 deg. norm=group
    # gives PoseNet* the GoogLePose recipe (experiments/table2.py runs both).
    c.model.norm, c.optim.decay, c.optim.warmup_steps = "none", "step", 0
  elif a.norm != "group":
    raise configlib.ConfigError(f"norm {a.norm!r}: use none or group")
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
