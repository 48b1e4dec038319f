"""CaffePose: CaffeNet (Caffe's AlexNet variant) regressing the 6-DOF pose.

variant="caffe" is BVLC CaffeNet: 96-256-384-384-256 channels, grouped conv2,
conv4, conv5 (two groups, as AlexNet's two GPUs), pooling before LRN, ceil-
mode pooling. variant="torchvision" is torchvision's AlexNet (64-192-384-
256-256, no groups, no LRN, floor pooling, adaptive 6x6 average pool), the
one whose ImageNet weights posejax.models.convert_torch can load.
"""

from __future__ import annotations

import flax.linen as nn

from posejax.models import layers

_CAFFE = ((96, 11, 4, 0, 1), (256, 5, 1, 2, 2), (384, 3, 1, 1, 1),
          (384, 3, 1, 1, 2), (256, 3, 1, 1, 2))  # channels, k, stride, pad, groups
_TORCHVISION = ((64, 11, 4, 2, 1), (192, 5, 1, 2, 1), (384, 3, 1, 1, 1),
                (256, 3, 1, 1, 1), (256, 3, 1, 1, 1))


class Model(layers.PoseRegressor):
  """Returns (pose [N, num_outputs], extras); extras["pre_logits"] is fc7."""

  @nn.compact
  def __call__(self, x, train: bool = False):
    layers.check_variant("caffenet", self.variant)
    layers.check_norm(self.norm)
    caffe = self.variant == "caffe"
    gn = self.norm == "group"
    drop = 0.5 if self.dropout else 0.0
    ops = self.ops
    for i, (c, k, s, p, g) in enumerate(_CAFFE if caffe else _TORCHVISION):
      x = ops.conv(layers.scaled(c, self.width, g), (k, k), (s, s),
                   padding=((p, p), (p, p)), feature_group_count=g,
                   use_bias=not gn, name=f"conv{i + 1}")(x)
      if gn:
        x = layers.group_norm(x, f"gn{i + 1}")
      x = ops.relu(x)
      if i in (0, 1, 4):
        x = ops.max_pool(x, 3, 2, ceil=caffe)
        if caffe and i < 2 and not gn:  # GroupNorm takes LRN's place
          x = layers.lrn(x)
    if not caffe:
      x = layers.adaptive_avg_pool(x, (6, 6))
    x = layers.flatten_chw(x)
    fc = layers.scaled(4096, self.width)
    for name in ("fc6", "fc7"):
      if not caffe:  # torchvision drops out before each FC, Caffe after
        x = nn.Dropout(drop, deterministic=not train)(x)
      x = nn.relu(nn.Dense(fc, kernel_init=layers.he_normal, name=name)(x))
      if caffe:
        x = nn.Dropout(drop, deterministic=not train)(x)
    pose = layers.PoseHead(self.num_outputs, layers.scaled(self.head_dim,
                                                           self.width),
                           drop, name="head")(x, train)
    return pose, {"pre_logits": x}
