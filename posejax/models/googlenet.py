"""GoogLePose: GoogLeNet (Inception v1) with its two auxiliary heads.

variant="caffe" is BVLC GoogLeNet: LRN after conv1 and conv2, biased convs,
5x5 convs in the third branch, 3x3/2 pools, aux heads (5x5/3 average pool,
1x1 conv 128, FC 1024) after inception 4a and 4d. variant="torchvision" is
torchvision's: BatchNorm after every conv and no LRN, a 3x3 conv where BVLC
has 5x5, a 2x2 pool before inception 5a, adaptive pools; its ImageNet weights
load through posejax.models.convert_torch.

BatchNorm is frozen (running statistics, never updated): gradient
accumulation must give the same update as one large batch, which batch
statistics of micro-batches would break, and fine-tuning at the paper's
small batches is where frozen BN is the usual choice.

Every head (main, aux1, aux2) ends in the paper's added FC and a final FC of
num_outputs (6 for GoogLePose, 7 = xyz + quaternion for PoseNet*).
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from posejax.models import layers

# name: (1x1, 3x3 reduce, 3x3, 5x5 reduce, 5x5, pool proj)
_INCEPTION = {
    "3a": (64, 96, 128, 16, 32, 32), "3b": (128, 128, 192, 32, 96, 64),
    "4a": (192, 96, 208, 16, 48, 64), "4b": (160, 112, 224, 24, 64, 64),
    "4c": (128, 128, 256, 24, 64, 64), "4d": (112, 144, 288, 32, 64, 64),
    "4e": (256, 160, 320, 32, 128, 128), "5a": (256, 160, 320, 32, 128, 128),
    "5b": (384, 192, 384, 48, 128, 128),
}


class ConvBlock(nn.Module):
  """conv + ReLU (Caffe), conv without bias + frozen BN + ReLU (torchvision),
  or conv without bias + GroupNorm + ReLU (norm="group")."""
  features: int
  kernel: int
  stride: int = 1
  bn: bool = False
  norm: str = "none"
  ops: layers.Ops = layers.PLAIN

  @nn.compact
  def __call__(self, x):
    p = self.kernel // 2
    affine = None
    if self.bn and self.norm == "none":
      affine = layers.FrozenBatchNorm(epsilon=1e-3, name="bn")(self.features)
    x = self.ops.conv(self.features, (self.kernel, self.kernel),
                      (self.stride, self.stride), padding=((p, p), (p, p)),
                      use_bias=not self.bn and self.norm == "none",
                      name="conv")(x, out_affine=affine)
    if self.norm == "group":
      x = layers.group_norm(x, "gn")
    return self.ops.relu(x)


class Inception(nn.Module):
  channels: tuple
  width: float
  bn: bool
  norm: str = "none"
  ops: layers.Ops = layers.PLAIN

  @nn.compact
  def __call__(self, x):
    c1, c3r, c3, c5r, c5, cp = (layers.scaled(c, self.width)
                                for c in self.channels)
    block = lambda *a, **k: ConvBlock(*a, bn=self.bn, norm=self.norm,
                                      ops=self.ops, **k)
    b1 = block(c1, 1, name="branch1")(x)
    b2 = block(c3r, 1, name="branch2_0")(x)
    b2 = block(c3, 3, name="branch2_1")(b2)
    b3 = block(c5r, 1, name="branch3_0")(x)
    # torchvision's GoogLeNet has a 3x3 here (a known deviation it keeps
    # for its released weights); BVLC's is 5x5.
    b3 = block(c5, 3 if self.bn else 5, name="branch3_1")(b3)
    b4 = self.ops.max_pool(x, 3, 1, pad=1)
    b4 = block(cp, 1, name="branch4_1")(b4)
    return jnp.concatenate([b1, b2, b3, b4], axis=-1)


class AuxHead(nn.Module):
  num_outputs: int
  width: float
  head_dim: int
  dropout: float
  bn: bool
  norm: str = "none"
  ops: layers.Ops = layers.PLAIN

  @nn.compact
  def __call__(self, x, train: bool):
    if self.bn:
      x = layers.adaptive_avg_pool(x, (4, 4))
    else:
      x = layers.avg_pool(x, 5, 3)
    x = ConvBlock(layers.scaled(128, self.width), 1, bn=self.bn,
                  norm=self.norm, ops=self.ops, name="conv")(x)
    x = nn.relu(nn.Dense(layers.scaled(1024, self.width),
                         kernel_init=layers.he_normal,
                         name="fc1")(layers.flatten_chw(x)))
    x = nn.Dropout(self.dropout, deterministic=not train)(x)
    return layers.PoseHead(self.num_outputs, self.head_dim, 0.0,
                           name="head")(x, train)


class Model(layers.PoseRegressor):
  """Returns (pose, {"aux1", "aux2", "pre_logits"})."""
  # The main head's input: 1 is the paper's global average pool; s > 1 pools
  # the last map to s x s bins and flattens them, so the head sees where
  # things are in the frame and not only what is there (yaw and pitch move
  # the scene across the image; a global mean is blind to that shift). At
  # the demo budget it generalized worse (docs/training.md), hence 1.
  pool: int = 1
  # CoordConv (Liu et al. 2018): two input channels holding each pixel's
  # column and row in [-1, 1], so features can say where they are and a
  # pan, which only shifts the image, is not lost to the convolutions'
  # shift invariance and the global mean.
  coords: bool = False

  @nn.compact
  def __call__(self, x, train: bool = False):
    layers.check_variant("googlenet", self.variant)
    if self.pool < 1:
      raise ValueError(f"model.pool must be >= 1, got {self.pool}")
    layers.check_norm(self.norm)
    bn = self.variant == "torchvision"
    lrn = not bn and self.norm == "none"  # GroupNorm takes LRN's place
    w = self.width
    head_dim = layers.scaled(self.head_dim, w)
    ops = self.ops
    block = lambda *a, **k: ConvBlock(*a, bn=bn, norm=self.norm, ops=ops, **k)
    if self.coords:
      x = layers.add_coords(x)
    x = block(layers.scaled(64, w), 7, 2, name="conv1")(x)
    x = ops.max_pool(x, 3, 2)
    if lrn:
      x = layers.lrn(x)
    x = block(layers.scaled(64, w), 1, name="conv2")(x)
    x = block(layers.scaled(192, w), 3, name="conv3")(x)
    if lrn:
      x = layers.lrn(x)
    x = ops.max_pool(x, 3, 2)
    extras = {}
    for name, channels in _INCEPTION.items():
      if name in ("4a", "5a"):
        x = ops.max_pool(x, 2 if (bn and name == "5a") else 3, 2)
      x = Inception(channels, w, bn, self.norm, ops,
                    name=f"inception{name}")(x)
      if name in ("4a", "4d"):
        aux = "aux1" if name == "4a" else "aux2"
        extras[aux] = AuxHead(self.num_outputs, w, head_dim,
                              0.7 if self.dropout else 0.0, bn, self.norm,
                              ops, name=aux)(x, train)
    if self.pool == 1:
      x = jnp.mean(x, axis=(1, 2))
    else:
      x = layers.flatten_chw(layers.adaptive_avg_pool(x, (self.pool,) * 2))
    extras["pre_logits"] = x
    x = nn.Dropout((0.2 if bn else 0.4) if self.dropout else 0.0,
                   deterministic=not train)(x)
    pose = layers.PoseHead(self.num_outputs, head_dim, 0.0, name="head")(
        x, train)
    return pose, extras
