"""VGGPose: VGG16 (configuration D) with a middle auxiliary pose head.

The paper adds an auxiliary loss in the middle of VGG16 as GoogLeNet has;
it sits after block 4 (pool4) and is built like GoogLeNet's aux head (5x5/3
average pool, 1x1 conv 128, FC 1024, dropout 0.7) plus the paper's added FC.
variant="torchvision" adds torchvision's adaptive 7x7 average pool before
fc6 so its ImageNet fc6 weights apply at any input size; at 224 both
variants are the same network.
"""

from __future__ import annotations

import flax.linen as nn

from posejax.models import layers
from posejax.models.googlenet import AuxHead

BLOCKS = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512),
          (512, 512, 512))


class Model(layers.PoseRegressor):
  """Returns (pose, {"aux1", "pre_logits"})."""

  @nn.compact
  def __call__(self, x, train: bool = False):
    layers.check_variant("vgg", self.variant)
    layers.check_norm(self.norm)
    gn = self.norm == "group"
    drop = 0.5 if self.dropout else 0.0
    head_dim = layers.scaled(self.head_dim, self.width)
    extras = {}
    ops = self.ops
    for b, block in enumerate(BLOCKS):
      for i, c in enumerate(block):
        x = ops.conv(layers.scaled(c, self.width), (3, 3),
                     padding=((1, 1), (1, 1)), use_bias=not gn,
                     name=f"conv{b + 1}_{i + 1}")(x)
        if gn:
          x = layers.group_norm(x, f"gn{b + 1}_{i + 1}")
        x = ops.relu(x)
      x = ops.max_pool(x, 2, 2, ceil=False)
      if b == 3:
        extras["aux1"] = AuxHead(self.num_outputs, self.width, head_dim,
                                 0.7 if self.dropout else 0.0, False,
                                 self.norm, ops, name="aux1")(x, train)
    if self.variant == "torchvision":
      x = layers.adaptive_avg_pool(x, (7, 7))
    x = layers.flatten_chw(x)
    fc = layers.scaled(4096, self.width)
    for name in ("fc6", "fc7"):
      x = nn.relu(nn.Dense(fc, kernel_init=layers.he_normal, name=name)(x))
      x = nn.Dropout(drop, deterministic=not train)(x)
    extras["pre_logits"] = x
    pose = layers.PoseHead(self.num_outputs, head_dim, 0.0, name="head")(
        x, train)
    return pose, extras
