"""GoogLePose: GoogLeNet with its two auxiliary heads regressing [x, y, z,
pitch, yaw, roll] from synthesized photos (the paper); real_fraction=0.5
mixes the real train frames into half of each batch (GoogLePose-dagger).

  python -m posejax.train --config configs/googlepose.py:preset=demo,scene_dir=SCENE,real_fraction=0.5 \
      --workdir runs/googlepose_dagger

Result (demo, the stadium, 3 seeds; experiments/results/table2.md):
testA 0.97 m / 1.82 deg, testC (off the path) 3.91 m / 5.53 deg.
"""

from configs import common
from posejax import configlib
from posejax.scene import scene_dir as sd


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", synth_name="",
                          real_fraction=0.0)
  c = common.base_config(a.preset, a.scene_dir,
                         sd.synth_name(a.synth_name, a.preset), "googlenet")
  c.data.real_fraction = a.real_fraction
  c.loss.aux_weights = {"aux1": 0.3, "aux2": 0.3}
  if a.preset != "paper":
    # CoordConv (each pixel's column and row beside the image before
    # conv1): GoogLePose-dagger's testA rotation fell from 2.00 to 1.76 deg,
    # beyond the seed spread (docs/training.md, "CoordConv").
    c.model.coords = True
  if a.preset == "demo":
    # 3e-3 rather than 1e-3: over 3 seeds GoogLePose-dagger's testB
    # rotation fell from 3.90 to 3.35 deg, ranges apart; 1e-2 lost position
    # (docs/training.md, "Learning rate").
    c.optim.base_lr = 3e-3
  if a.preset == "paper":
    c.optim.base_lr, c.optim.decay_factor = 1e-6, 0.2
  return c
