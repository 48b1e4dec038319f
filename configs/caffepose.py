"""CaffePose: CaffeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

  python -m posejax.train --config configs/caffepose.py:preset=demo,scene_dir=SCENE \
      --workdir runs/caffepose

Result: not measured with the current recipe (the 2026-12-14 recipe's, under-
trained: docs/studies/2026-12-14-evaluation-old-recipe.md).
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
