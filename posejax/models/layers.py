"""Building blocks the model families share: Caffe's LRN and ceil-mode
pooling, torchvision's adaptive average pooling, and the paper's pose head.

Layouts are NHWC; converters (posejax.convert_torch) handle torch's NCHW.
"""

from __future__ import annotations

import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# He init keeps activations from shrinking through 8-22 ReLU layers when a
# model trains from scratch (flax's default lecun_normal halves variance per
# layer, which stalls the deep non-BN GoogLeNet).
conv_init = nn.initializers.variance_scaling(2.0, "fan_in", "normal")
# The final regressor starts near zero so the first steps do not fling the
# prediction (and the loss) far from the targets' scale.
out_init = nn.initializers.normal(0.01)


def scaled(channels: int, width: float, multiple: int = 1) -> int:
  """Channel count at a width multiplier, at least 4, a multiple of `multiple`."""
  c = max(4, int(round(channels * width)))
  return int(math.ceil(c / multiple) * multiple)


def lrn(x, size: int = 5, alpha: float = 1e-4, beta: float = 0.75,
        k: float = 1.0):
  """Caffe's across-channel LRN: x / (k + alpha/size * sum_window x^2)^beta.

  torch.nn.LocalResponseNorm uses the same formula (alpha divided by size).
  """
  sq = jnp.square(x)
  half = size // 2
  window = jax.lax.reduce_window(
      sq, 0.0, jax.lax.add, (1, 1, 1, size), (1, 1, 1, 1),
      ((0, 0), (0, 0), (0, 0), (half, size - 1 - half)))
  return x / jnp.power(k + (alpha / size) * window, beta)


def _ceil_pads(size: int, window: int, stride: int, pad: int):
  """Caffe/torch ceil_mode: extra right padding so the last window fits."""
  out = -(-(size + 2 * pad - window) // stride) + 1
  # torch and Caffe drop a last window that would start inside the padding.
  if (out - 1) * stride >= size + pad:
    out -= 1
  extra = max(0, (out - 1) * stride + window - size - 2 * pad)
  return (pad, pad + extra)


def max_pool(x, window: int, stride: int, pad: int = 0, ceil: bool = True):
  """Max pooling as Caffe (ceil_mode) or floor mode, padding with -inf."""
  if ceil:
    pads = (_ceil_pads(x.shape[1], window, stride, pad),
            _ceil_pads(x.shape[2], window, stride, pad))
  else:
    pads = ((pad, pad), (pad, pad))
  if stride == 1:
    return nn.max_pool(x, (window, window), (stride, stride), padding=pads)
  return _strided_max_pool(x, window, stride, pads)


def _strided_max_pool(x, window: int, stride: int, pads):
  """nn.max_pool's forward as a maximum over window*window strided slices.

  Why: XLA's CPU backend lowers reduce_window's gradient (select_and_scatter)
  to a slow generic loop: it was 2-3 s of a 10 s VGG16 step at 224 px, and
  this form's gradient (selects and pads) runs 3.6-7.8x faster for strided
  pools (docs/performance.md). Ties split the gradient between the tied
  inputs where select_and_scatter gives it to one; after a ReLU the only ties
  are zeros, whose gradient the ReLU drops, so the parameters' gradients are
  the same. For stride 1 (GoogLeNet's 3x3/1 branch pool) the slices were
  slower, so max_pool keeps reduce_window there.
  """
  (top, bottom), (left, right) = pads
  if top or bottom or left or right:
    x = jnp.pad(x, ((0, 0), (top, bottom), (left, right), (0, 0)),
                constant_values=-jnp.inf)
  n, h, w, c = x.shape
  out_h = (h - window) // stride + 1
  out_w = (w - window) // stride + 1
  out = None
  for i in range(window):
    for j in range(window):
      tap = jax.lax.slice(
          x, (0, i, j, 0),
          (n, i + stride * (out_h - 1) + 1, j + stride * (out_w - 1) + 1, c),
          (1, stride, stride, 1))
      out = tap if out is None else jnp.maximum(out, tap)
  return out


def avg_pool(x, window: int, stride: int):
  """Average pooling without padding (the aux heads' 5x5/3 pool)."""
  window = min(window, x.shape[1], x.shape[2])
  return nn.avg_pool(x, (window, window), (stride, stride), padding="VALID")


def adaptive_avg_pool(x, out_hw: Sequence[int]):
  """torch.nn.AdaptiveAvgPool2d: bins [floor(i*H/o), ceil((i+1)*H/o))."""
  h, w = x.shape[1], x.shape[2]
  oh, ow = out_hw
  if (h, w) == (oh, ow):
    return x
  rows = []
  for i in range(oh):
    r0, r1 = (i * h) // oh, -(-((i + 1) * h) // oh)
    cols = []
    for j in range(ow):
      c0, c1 = (j * w) // ow, -(-((j + 1) * w) // ow)
      cols.append(jnp.mean(x[:, r0:r1, c0:c1, :], axis=(1, 2)))
    rows.append(jnp.stack(cols, axis=1))
  return jnp.stack(rows, axis=1)


def flatten_chw(x):
  """Flattens NHWC in torch's (C, H, W) order, so a converted fc6 applies as is.

  Costs one transpose; it is what lets torchvision's fc weights load without
  permuting them (and keeps one flatten order for every variant).
  """
  return jnp.transpose(x, (0, 3, 1, 2)).reshape(x.shape[0], -1)


def sum_rows(x: jax.Array) -> jax.Array:
  """Sum over every axis but the last, folding 32 rows at a time.

  Why: XLA's CPU backend turns a sum over many rows (a conv bias's gradient:
  N*H*W rows) into reduce-window + reduce, and both loops are slow; a sum
  over an axis of 32 is left alone and vectorizes. Measured on
  [16, 224, 224, 64]: 38 ms against jnp.sum's 247 ms, and closer to a
  float64 sum (docs/performance.md).
  """
  x = x.reshape(-1, x.shape[-1])
  while x.shape[0] > 32:
    if x.shape[0] % 32:
      x = jnp.pad(x, ((0, -x.shape[0] % 32), (0, 0)))
    x = x.reshape(-1, 32, x.shape[-1]).sum(1)
  return x.sum(0)


@jax.custom_vjp
def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
  """y + bias over the last axis, with the bias gradient from sum_rows."""
  return y + bias


def _add_bias_fwd(y, bias):
  return y + bias, jnp.zeros((0,), bias.dtype)


def _add_bias_bwd(bias_like, g):
  return g, sum_rows(g).astype(bias_like.dtype)


add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


class Conv(nn.Module):
  """nn.Conv's parameters (HWIO `kernel`, `bias`) and forward, NHWC.

  Its own module only so the bias add is add_bias: the same parameter tree
  as nn.Conv (checkpoints and posejax.convert_torch are unchanged).
  """
  features: int
  kernel_size: Sequence[int]
  strides: Sequence[int] = (1, 1)
  padding: Sequence[tuple[int, int]] = ((0, 0), (0, 0))
  feature_group_count: int = 1
  use_bias: bool = True
  kernel_init: nn.initializers.Initializer = conv_init

  @nn.compact
  def __call__(self, x):
    in_features = x.shape[-1] // self.feature_group_count
    kernel = self.param("kernel", self.kernel_init,
                        (*self.kernel_size, in_features, self.features))
    y = jax.lax.conv_general_dilated(
        x, kernel.astype(x.dtype), tuple(self.strides),
        [tuple(p) for p in self.padding],
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=self.feature_group_count)
    if self.use_bias:
      bias = self.param("bias", nn.initializers.zeros, (self.features,))
      y = add_bias(y, bias.astype(y.dtype))
    return y


class PoseHead(nn.Module):
  """The paper's change: a new FC (ReLU, dropout) before the final FC(out).

  Named fc_new / fc_out so the optimizer can give them the larger learning
  rate multiplier (optim.lr_mults matches on those names).
  """
  num_outputs: int
  dim: int
  dropout: float = 0.0

  @nn.compact
  def __call__(self, x, train: bool):
    x = nn.relu(nn.Dense(self.dim, name="fc_new")(x))
    x = nn.Dropout(self.dropout, deterministic=not train)(x)
    return nn.Dense(self.num_outputs, kernel_init=out_init, name="fc_out")(x)


def init_params(model: nn.Module, input_shape, seed: int):
  """Variables for `model` drawn with numpy, leaf by leaf.

  Same distributions as the modules declare (He-normal kernels, N(0, 0.01)
  for fc_out, zero biases, unit BN scale/variance), but without running
  `model.init` through XLA: on this 2-core CPU jit-compiling GoogLeNet's
  init took 4 minutes and running it eagerly 1-2 (one small compile per
  parameter shape). Each leaf's generator is seeded by (seed, its path), so
  adding a layer does not change the others' initial values.
  """
  import zlib  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  shapes = jax.eval_shape(
      lambda: model.init(jax.random.key(0), jnp.zeros(input_shape, jnp.float32)))

  def leaf(path, spec):
    keys = [getattr(k, "key", str(k)) for k in path]
    name = "/".join(keys)
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    shape = spec.shape
    if keys[-1] == "kernel":
      fan_in = int(np.prod(shape[:-1]))
      std = 0.01 if "fc_out" in keys else np.sqrt(2.0 / fan_in)
      value = rng.normal(0.0, std, shape)
    elif keys[-1] in ("scale", "var"):
      value = np.ones(shape)
    else:  # bias, BN bias and mean
      value = np.zeros(shape)
    return jnp.asarray(value.astype(spec.dtype))

  return jax.tree_util.tree_map_with_path(leaf, shapes)


VARIANTS = ("caffe", "torchvision")


def check_variant(family: str, variant: str) -> None:
  """Every family has Caffe's layout and torchvision's (for its weights)."""
  if variant not in VARIANTS:
    raise ValueError(f"{family} variant {variant!r}: use caffe or torchvision")
