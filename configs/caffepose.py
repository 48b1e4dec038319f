"""CaffePose: CaffeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

Command:
  python -m posejax.train --config configs/caffepose.py:preset=demo,scene_dir=data/x \
      --workdir runs/caffepose
Result with the old recipe (no norm, metres + degrees, 300 steps; demo
preset, stadium demo scene, 2-core CPU, 2026-12-14,
the table2 of that day): testA median 11.10 m / 44.46 deg, testB
11.82 m / 38.72 deg (under-trained: docs/evaluation.md).
Not rerun with the 2026-12-17 recipe (GroupNorm, standardized residuals,
1000 steps): docs/training.md.
"""

from configs import common
from posejax import configlib
from posejax.scene import scene_dir as sd


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", synth_name="",
                          real_fraction=0.0)
  c = common.base_config(a.preset, a.scene_dir,
                         sd.synth_name(a.synth_name, a.preset), "caffenet")
  c.data.real_fraction = a.real_fraction
  if a.preset == "paper":
    c.optim.base_lr, c.optim.decay_factor = 1e-5, 0.1
  return c
