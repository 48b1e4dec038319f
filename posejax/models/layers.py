"""Building blocks the model families share: Caffe's LRN and ceil-mode
pooling, torchvision's adaptive average pooling, and the paper's pose head.

Layouts are NHWC; converters (posejax.convert_torch) handle torch's NCHW.
"""

from __future__ import annotations

import functools
import math
import os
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


def cpu_tricks() -> bool:
  """Whether the XLA:CPU workarounds in this module apply (read at trace time).

  They exist for XLA's CPU backend alone (each says why below). On a GPU or
  TPU every one of them is its plain form: nn.max_pool's reduce_window,
  jnp.sum, nn.relu, y + bias and no conditional, because a conditional
  there syncs with the host and cuDNN and XLA:GPU fuse the plain ops well.
  POSEJAX_PLAIN_XLA=1 takes the plain path on the CPU too, so a test can
  check that both paths compute the same thing.
  """
  return (jax.default_backend() == "cpu"
          and os.environ.get("POSEJAX_PLAIN_XLA", "") != "1")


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
  (top, bottom), (left, right) = pads
  if top or bottom or left or right:
    x = jnp.pad(x, ((0, 0), (top, bottom), (left, right), (0, 0)),
                constant_values=-jnp.inf)
  if not cpu_tricks():
    return jax.lax.reduce_window(x, -jnp.inf, jax.lax.max,
                                 (1, window, window, 1),
                                 (1, stride, stride, 1), "VALID")
  return _max_pool_valid(x, window, stride)


def _pool_taps(x, window: int, stride: int, out_hw):
  """(i, j, x[:, i::stride, j::stride]) for each window offset, output-sized."""
  n, _, _, c = x.shape
  out_h, out_w = out_hw
  for i in range(window):
    for j in range(window):
      yield i, j, jax.lax.slice(
          x, (0, i, j, 0),
          (n, i + stride * (out_h - 1) + 1, j + stride * (out_w - 1) + 1, c),
          (1, stride, stride, 1))


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def _max_pool_valid(x, window: int, stride: int):
  """Unpadded max pooling: a maximum over window*window strided slices.

  Why not nn.max_pool: XLA's CPU backend lowers reduce_window's gradient
  (select_and_scatter) to a slow generic loop, 2-3 s of a 10 s VGG16 step
  at 224 px. Autodiff through the slices' maximum was faster but wrote one
  input-sized padded array per window offset (nine for a 3x3 pool) and XLA
  fused them into the next reduction. The gradient here is gathered: each
  window's first maximum (select_and_scatter's and torch's tie rule) is
  found once, then each stride phase of the input gradient is one sum over
  offsets read through shifted slices of g (_max_pool_bwd). Fwd + bwd, 3x3/2
  on [16, 112, 112, 64]: 49 ms against reduce_window's 195, 3x3/1 on
  [16, 28, 28, 192]: 15 (docs/performance.md).
  """
  h, w = x.shape[1:3]
  out_hw = ((h - window) // stride + 1, (w - window) // stride + 1)
  out = None
  for _, _, tap in _pool_taps(x, window, stride, out_hw):
    out = tap if out is None else jnp.maximum(out, tap)
  return out


def _max_pool_fwd(x, window, stride):
  out = _max_pool_valid(x, window, stride)
  return out, (x, out)


def _max_pool_bwd(window, stride, residuals, g):
  x, out = residuals
  n, h, w, c = x.shape
  out_h, out_w = out.shape[1:3]
  # Which window offset holds each window's first maximum (the tie rule),
  # as one small output-sized array: the sums below then read it and g
  # through shifted slices, one fusion per stride phase, where a pad per
  # offset (the gradient scattered back) cost one fusion and one
  # input-sized write each (81 in GoogLeNet's 3x3/1 branch pools).
  index = jnp.int8 if window * window < 128 else jnp.int32
  first = jnp.full(out.shape, -1, index)
  for i, j, tap in _pool_taps(x, window, stride, (out_h, out_w)):
    first = jnp.where((first < 0) & (tap == out), i * window + j, first)
  if window == stride:  # windows tile the input: broadcast, no shifts
    offsets = (jnp.arange(window)[:, None] * window
               + jnp.arange(window)[None, :]).astype(index)
    grad = jnp.where(first[:, :, None, :, None, :]
                     == offsets[None, None, :, None, :, None],
                     g[:, :, None, :, None, :], jnp.zeros((), g.dtype))
    grad = grad.reshape(n, out_h * window, out_w * window, c)
    return (jnp.pad(grad, ((0, 0), (0, h - out_h * window),
                           (0, w - out_w * window), (0, 0))),)
  # Input row stride * a + r (phase r) gets offset i = r + stride * t's
  # gradient from output row a - t: padding g and `first` by the largest t
  # in front makes every shift a slice.
  reach = (window - 1) // stride
  rows, cols = -(-h // stride), -(-w // stride)
  pads = ((0, 0, 0), (reach, rows - out_h, 0), (reach, cols - out_w, 0),
          (0, 0, 0))
  zero = jnp.zeros((), g.dtype)
  g_padded = jax.lax.pad(g, zero, pads)
  first_padded = jax.lax.pad(first, jnp.asarray(-1, index), pads)

  def shifted(a, t, u):
    return jax.lax.slice(a, (0, reach - t, reach - u, 0),
                         (n, reach - t + rows, reach - u + cols, c))

  phases = {}
  for i in range(window):
    for j in range(window):
      t, u = i // stride, j // stride
      share = jnp.where(shifted(first_padded, t, u) == i * window + j,
                        shifted(g_padded, t, u), zero)
      key = (i % stride, j % stride)
      phases[key] = share if key not in phases else phases[key] + share
  if stride == 1:
    return (phases[(0, 0)][:, :h, :w, :],)
  empty = jnp.zeros((n, rows, cols, c), g.dtype)
  grad = jnp.stack([
      jnp.stack([phases.get((r, s), empty) for s in range(stride)], axis=3)
      for r in range(stride)], axis=2)
  grad = grad.reshape(n, rows * stride, cols * stride, c)
  return (grad[:, :h, :w, :],)


_max_pool_valid.defvjp(_max_pool_fwd, _max_pool_bwd)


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


def sum_rows(x: jax.Array) -> jax.Array:
  """Sum over every axis but the last, folding 32 rows at a time.

  Why: XLA's CPU backend turns a sum over many rows (a conv bias's gradient:
  N*H*W rows) into reduce-window + reduce, and both loops are slow; a sum
  over an axis of 32 is left alone and vectorizes. Measured on
  [16, 224, 224, 64]: 38 ms against jnp.sum's 247 ms, and closer to a
  float64 sum (docs/performance.md).
  """
  x = x.reshape(-1, x.shape[-1])
  if not cpu_tricks():
    return x.sum(0)
  while x.shape[0] > 32:
    if x.shape[0] % 32:
      x = jnp.pad(x, ((0, -x.shape[0] % 32), (0, 0)))
    x = x.reshape(-1, 32, x.shape[-1]).sum(1)
  return x.sum(0)


def _same(v):
  return v


def _plus_zero(v):  # x again; a different jaxpr, or jax inlines the cond
  return v + jnp.zeros((), v.dtype)


def _through_conditional(x: jax.Array, token) -> jax.Array:
  """x out of a conditional on `token() == token()`, on CPU only.

  Both branches return x (x + 0 in the other, as jax inlines a cond whose
  branches are the same), so the predicate, false only when the token is
  NaN, changes nothing but a zero's sign; it only has to be unknown at
  compile time. Other backends get x: a GPU conditional would sync with
  the host.
  """
  if not cpu_tricks():
    return x
  value = token()
  return jax.lax.cond(value == value, _same, _plus_zero, x)


def materialize(x: jax.Array) -> jax.Array:
  """x, stored once, so XLA:CPU reads it rather than recomputing it.

  Why: XLA's CPU backend fuses a cheap elementwise producer (a conv's bias
  add and ReLU) into every consumer, including the transposes it puts in
  front of the weight-gradient convolutions, and there the fused loop runs
  3x slower than a transpose of a stored array ([16, 112, 112, 128]: 139
  against 43 ms). A conditional is a fusion boundary XLA does not look
  through (optimization_barrier is expanded before fusion on CPU), so x
  crosses it as a buffer: three 3x3 conv + ReLU layers, fwd + bwd, 3.0 ->
  2.5 s (docs/performance.md). The predicate reads x's first element
  (_through_conditional).
  """
  return _through_conditional(x, lambda: x.reshape(-1)[0])


def after(x: jax.Array, tree) -> jax.Array:
  """x, available only once every leaf of `tree` has been computed.

  Why: the k micro-batches of an accumulated train step are independent
  until their gradients are summed, and XLA:CPU's default scheduler
  (concurrency-optimized) is free to run them side by side, with several
  micro-batches' activations live at once; each then ran slower than a
  batch-16 step alone. Reading the next micro-batch's images through a
  conditional whose predicate depends on the gradients so far runs them
  one after the other, while each keeps its own concurrency (the
  memory-optimized scheduler orders them too, but gives that up: GoogLeNet
  at batch 16 ran 0.65x under it). Batch 90 in 6 micro-batches, A/B in one
  process: GoogLeNet 6.87 -> 4.91 s, VGG16 50.9 -> 37.7, CaffeNet 2.53 ->
  2.37 (docs/performance.md). The predicate reads the first element of
  every leaf (_through_conditional).
  """
  return _through_conditional(x, lambda: sum(
      leaf.reshape(-1)[0].astype(jnp.float32)
      for leaf in jax.tree.leaves(tree)))


def relu_stored(x: jax.Array) -> jax.Array:
  """nn.relu, through _relu_stored on XLA:CPU (cpu_tricks)."""
  return _relu_stored(x) if cpu_tricks() else nn.relu(x)


@jax.custom_vjp
def _relu_stored(x: jax.Array) -> jax.Array:
  """ReLU; under differentiation its output and its input's gradient each
  go through materialize (a conv's activation, and the gradient at its
  output, are what XLA:CPU recomputed in the weight-gradient transposes and
  the bias gradient's sums). Without differentiation (inference) it is
  nn.relu: there the conditional would only add a copy."""
  return nn.relu(x)


def _relu_stored_fwd(x):
  y = materialize(nn.relu(x))
  return y, y


def _relu_stored_bwd(y, g):
  # nn.relu's gradient: g where x > 0 (so 0 at x = 0 and at NaN), i.e. y > 0.
  return (materialize(jnp.where(y > 0, g, jnp.zeros((), g.dtype))),)


_relu_stored.defvjp(_relu_stored_fwd, _relu_stored_bwd)


def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
  """y + bias over the last axis; on XLA:CPU its bias gradient is sum_rows's."""
  return _add_bias(y, bias) if cpu_tricks() else y + bias


@jax.custom_vjp
def _add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
  return y + bias


def _add_bias_fwd(y, bias):
  return y + bias, jnp.zeros((0,), bias.dtype)


def _add_bias_bwd(bias_like, g):
  return g, sum_rows(g).astype(bias_like.dtype)


_add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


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
  def __call__(self, x, out_affine=None):
    """conv(x) [+ bias]; with out_affine=(scale, shift), conv(x) * scale + shift.

    The per-output-channel affine is folded into the kernel (kernel * scale)
    and the shift added with add_bias, so a frozen BatchNorm after the conv
    costs no pass over the activations, and its parameters' gradients come
    from weight-sized products and one sum_rows instead of two reductions
    over N*H*W (XLA:CPU's slowest ops in GoogLeNet's step).
    """
    in_features = x.shape[-1] // self.feature_group_count
    kernel = self.param("kernel", self.kernel_init,
                        (*self.kernel_size, in_features, self.features))
    if out_affine is not None:
      kernel = kernel * out_affine[0]
    y = jax.lax.conv_general_dilated(
        x, kernel.astype(x.dtype), tuple(self.strides),
        [tuple(p) for p in self.padding],
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=self.feature_group_count)
    if self.use_bias:
      bias = self.param("bias", nn.initializers.zeros, (self.features,))
      y = add_bias(y, bias.astype(y.dtype))
    if out_affine is not None:
      y = add_bias(y, out_affine[1].astype(y.dtype))
    return y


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
