"""Building blocks the model families share: Caffe's LRN and ceil-mode
pooling, torchvision's adaptive average pooling, the paper's pose head, and
`Ops`, the forms of the layers a backend may run differently.

Everything here is the plain flax/lax form. A model takes its convolutions,
ReLUs and max pools from its `ops` field (PLAIN by default), so the trainer
can hand it XLA:CPU's forms (posejax.models.backends) without the model
knowing; the numbers and the parameter tree are the same either way.

Layouts are NHWC; converters (posejax.models.convert_torch) handle torch's NCHW.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# He init keeps activations from shrinking through 8-22 ReLU layers when a
# model trains from scratch (flax's default lecun_normal halves variance per
# layer, which stalls the deep non-BN GoogLeNet).
he_normal = nn.initializers.variance_scaling(2.0, "fan_in", "normal")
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


def pool_padding(x, window: int, stride: int, pad: int = 0,
                 ceil: bool = True):
  """x padded with -inf for Caffe's ceil-mode (or floor-mode) max pooling,
  so that a VALID pool over the result is the layer's pool."""
  if ceil:
    pads = (_ceil_pads(x.shape[1], window, stride, pad),
            _ceil_pads(x.shape[2], window, stride, pad))
  else:
    pads = ((pad, pad), (pad, pad))
  (top, bottom), (left, right) = pads
  if top or bottom or left or right:
    x = jnp.pad(x, ((0, 0), (top, bottom), (left, right), (0, 0)),
                constant_values=-jnp.inf)
  return x


def max_pool(x, window: int, stride: int, pad: int = 0, ceil: bool = True):
  """Max pooling as Caffe (ceil_mode) or floor mode, padding with -inf."""
  x = pool_padding(x, window, stride, pad, ceil)
  # By keyword, as ONNX converters that patch flax.linen's pooling
  # (jax2onnx) call it, and then emit one MaxPool (their generic
  # reduce_window is a 4-D pool ONNX Runtime lacks).
  return nn.max_pool(x, window_shape=(window, window),
                     strides=(stride, stride), padding="VALID")


def avg_pool(x, window: int, stride: int):
  """Average pooling without padding (the aux heads' 5x5/3 pool)."""
  window = min(window, x.shape[1], x.shape[2])
  return nn.avg_pool(x, window_shape=(window, window),
                     strides=(stride, stride), padding="VALID")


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


def add_coords(x):
  """NHWC -> NHW(C+2): each pixel's column and row in [-1, 1] appended."""
  n, h, w, _ = x.shape
  cols = jnp.broadcast_to(jnp.linspace(-1.0, 1.0, w, dtype=x.dtype)[None, :],
                          (h, w))
  rows = jnp.broadcast_to(jnp.linspace(-1.0, 1.0, h, dtype=x.dtype)[:, None],
                          (h, w))
  grid = jnp.broadcast_to(jnp.stack([cols, rows], -1), (n, h, w, 2))
  return jnp.concatenate([x, grid], axis=-1)


def flatten_chw(x):
  """Flattens NHWC in torch's (C, H, W) order, so a converted fc6 applies as is.

  Costs one transpose; it is what lets torchvision's fc weights load without
  permuting them (and keeps one flatten order for every variant).
  """
  return jnp.transpose(x, (0, 3, 1, 2)).reshape(x.shape[0], -1)


class Conv(nn.Module):
  """nn.Conv's parameters (HWIO `kernel`, `bias`) and forward, NHWC.

  Its own module for out_affine (a frozen BatchNorm folded in) and so a
  backend can replace `convolve` and `add_bias` (posejax.models.xla_cpu.Conv)
  keeping nn.Conv's parameter tree (checkpoints and convert_torch load as
  they are). feature_group_count = the input's channels is a depthwise conv.
  """
  features: int
  kernel_size: Sequence[int]
  strides: Sequence[int] = (1, 1)
  padding: Sequence[tuple[int, int]] = ((0, 0), (0, 0))
  feature_group_count: int = 1
  use_bias: bool = True
  kernel_init: nn.initializers.Initializer = he_normal

  @nn.compact
  def __call__(self, x, out_affine=None):
    """conv(x) [+ bias]; with out_affine=(scale, shift), conv(x) * scale + shift.

    The per-output-channel affine is folded into the kernel (kernel * scale)
    and the shift added as a bias, so a frozen BatchNorm after the conv
    costs no pass over the activations, and its parameters' gradients come
    from weight-sized products and one bias-gradient sum instead of two
    reductions over N*H*W (XLA:CPU's slowest ops in GoogLeNet's step).
    """
    in_features = x.shape[-1] // self.feature_group_count
    kernel = self.param("kernel", self.kernel_init,
                        (*self.kernel_size, in_features, self.features))
    if out_affine is not None:
      kernel = kernel * out_affine[0]
    y = self.convolve(x, kernel.astype(x.dtype))
    if self.use_bias:
      bias = self.param("bias", nn.initializers.zeros, (self.features,))
      y = self.add_bias(y, bias.astype(y.dtype))
    if out_affine is not None:
      y = self.add_bias(y, out_affine[1].astype(y.dtype))
    return y

  def convolve(self, x, kernel):
    return jax.lax.conv_general_dilated(
        x, kernel, tuple(self.strides), [tuple(p) for p in self.padding],
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=self.feature_group_count)

  def add_bias(self, y, bias):
    return y + bias


class FrozenBatchNorm(nn.Module):
  """BatchNorm at its running statistics, as a per-channel (scale, shift).

  The same variables as nn.BatchNorm (params scale/bias, batch_stats
  mean/var), so checkpoints and torchvision weights load unchanged; it
  returns the affine for Conv(out_affine=...) to fold rather than applying
  it: y = (x - mean) / sqrt(var + eps) * scale + bias = x * s + (bias - mean * s).
  """
  epsilon: float = 1e-5

  @nn.compact
  def __call__(self, features: int):
    gamma = self.param("scale", nn.initializers.ones, (features,))
    beta = self.param("bias", nn.initializers.zeros, (features,))
    mean = self.variable("batch_stats", "mean", jnp.zeros, (features,)).value
    var = self.variable("batch_stats", "var", jnp.ones, (features,)).value
    s = gamma * jax.lax.rsqrt(var + self.epsilon)
    return s, beta - mean * s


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
    x = nn.relu(nn.Dense(self.dim, kernel_init=he_normal, name="fc_new")(x))
    x = nn.Dropout(self.dropout, deterministic=not train)(x)
    return nn.Dense(self.num_outputs, kernel_init=out_init, name="fc_out")(x)


VARIANTS = ("caffe", "torchvision")
# config.model.norm: "none" keeps the variant's own layout (Caffe's LRN,
# torchvision's frozen BN); "group" puts a GroupNorm after every conv, for
# training from scratch, where the un-normalized nets needed a tuned rate and
# still diverged (docs/training.md); frozen BN would normalize nothing there.
NORMS = ("none", "group")


def check_norm(norm: str) -> None:
  if norm not in NORMS:
    raise ValueError(f"model.norm {norm!r}: use one of {', '.join(NORMS)}")


def group_norm(x, name: str):
  """GroupNorm over at most 8 groups of the channels (as many as divide them).

  8 rather than GroupNorm's usual 32: at the demo's width 0.25 some convs
  have 4-16 channels. Its statistics are per image, so k accumulated
  micro-batches still give the full batch's gradient (BatchNorm's would not).
  """
  groups = math.gcd(x.shape[-1], 8)
  return nn.GroupNorm(num_groups=groups, epsilon=1e-5, name=name)(x)


def check_variant(family: str, variant: str) -> None:
  """Every family has Caffe's layout and torchvision's (for its weights)."""
  if variant not in VARIANTS:
    raise ValueError(f"{family} variant {variant!r}: use caffe or torchvision")


@dataclasses.dataclass(frozen=True)
class Ops:
  """The layers a backend may run in another form: a model builds its
  convolutions (`conv`, a module with Conv's parameters and arguments), its
  conv activations (`relu`) and its max pools (`max_pool(x, window, stride,
  pad=0, ceil=True)`) from these. posejax.models.backends picks them."""
  conv: type = Conv
  relu: Callable = nn.relu
  max_pool: Callable = max_pool


PLAIN = Ops()


class PoseRegressor(nn.Module):
  """The fields every family's `Model` shares (models.build sets them):
  `Model(...)(images, train)` returns (pose [N, num_outputs], extras).

  width scales every layer's channels (layers.scaled); head_dim is the
  paper's added FC; dropout switches the family's own dropout layers;
  variant picks the layer layout (Caffe's, or torchvision's for its
  weights); norm="group" puts a GroupNorm after every conv; ops: the forms
  of its convs, ReLUs and max pools (posejax.models.backends).
  """
  num_outputs: int = 6
  width: float = 1.0
  head_dim: int = 2048
  dropout: bool = True
  variant: str = "caffe"
  norm: str = "none"
  ops: Ops = PLAIN
