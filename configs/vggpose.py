"""VGGPose: VGG16 with a middle auxiliary head, regressing the 6-DOF pose.

  python -m posejax.train --config configs/vggpose.py:preset=demo,scene_dir=SCENE \
      --workdir runs/vggpose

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
                         sd.synth_name(a.synth_name, a.preset), "vgg16")
  c.data.real_fraction = a.real_fraction
  c.loss.aux_weights = {"aux1": 0.3}
  if a.preset == "paper":
    c.optim.base_lr, c.optim.decay_factor = 1e-6, 0.9
    c.optim.lr_mults = (("fc_new|fc_out|aux1", 10.0),)  # the aux head is new
  return c
