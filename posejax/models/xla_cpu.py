"""XLA:CPU's forms of the layers and of the train step's sums.

XLA's CPU backend runs some ops far slower than their arithmetic needs:
reduce_window's gradient, long sums, cheap producers fused into every
consumer, independent micro-batches scheduled side by side, grouped
convolutions, compiling an init. Each function here is the same
computation in a form it runs well; each says why and what it measured
(docs/performance.md). Nothing in posejax.models' families imports this
module: posejax.models.backends hands its forms (OPS, and the step's
sum_rows, after and init_variables) to the trainer and the predictor on
the CPU, and the plain ones elsewhere. tests/test_models.py checks that
both give the same outputs and gradients.
"""

from __future__ import annotations

import functools
import zlib

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from posejax.models import layers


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
def max_pool_valid(x, window: int, stride: int):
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
  out = max_pool_valid(x, window, stride)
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


max_pool_valid.defvjp(_max_pool_fwd, _max_pool_bwd)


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


def _same(v):
  return v


def _plus_zero(v):  # x again; a different jaxpr, or jax inlines the cond
  return v + jnp.zeros((), v.dtype)


def _through_conditional(x: jax.Array, token) -> jax.Array:
  """x out of a conditional on `token() == token()`.

  Both branches return x (x + 0 in the other, as jax inlines a cond whose
  branches are the same), so the predicate, false only when the token is
  NaN, changes nothing but a zero's sign; it only has to be unknown at
  compile time. CPU only: a GPU conditional would sync with the host.
  """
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


@jax.custom_vjp
def relu(x: jax.Array) -> jax.Array:
  """ReLU; under differentiation its output and its input's gradient each
  go through materialize (a conv's activation, and the gradient at its
  output, are what XLA:CPU recomputed in the weight-gradient transposes and
  the bias gradient's sums). Without differentiation (inference) it is
  nn.relu: there the conditional would only add a copy."""
  return nn.relu(x)


def _relu_fwd(x):
  y = materialize(nn.relu(x))
  return y, y


def _relu_bwd(y, g):
  # nn.relu's gradient: g where x > 0 (so 0 at x = 0 and at NaN), i.e. y > 0.
  return (materialize(jnp.where(y > 0, g, jnp.zeros((), g.dtype))),)


relu.defvjp(_relu_fwd, _relu_bwd)


@jax.custom_vjp
def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
  """y + bias over the last axis, its bias gradient summed by sum_rows."""
  return y + bias


def _add_bias_fwd(y, bias):
  return y + bias, jnp.zeros((0,), bias.dtype)


def _add_bias_bwd(bias_like, g):
  return g, sum_rows(g).astype(bias_like.dtype)


add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


def max_pool(x, window: int, stride: int, pad: int = 0, ceil: bool = True):
  """layers.max_pool, its VALID pool as max_pool_valid."""
  return max_pool_valid(layers.pool_padding(x, window, stride, pad, ceil),
                        window, stride)


def depthwise_taps(x, kernel, stride: int, padding):
  """Depthwise conv (HWIO kernel [k, k, 1, C]) as k*k strided slices of the
  padded input, each scaled by its tap's per-channel weights and summed.

  Why: XLA:CPU runs a convolution with feature_group_count = C as a slow
  generic loop: 365 ms for a 3x3/2 one on [32, 56, 56, 96] against 25 ms
  here, fwd + bwd 1106 against 116 (the slices' multiply-adds fuse);
  EffPose's demo train step (batch 32, 112 px) 6.0 -> 1.1 s. Its gradient
  is autodiff's: a custom VJP (the input gradient as taps over the dilated
  output gradient) gained nothing in that step.
  """
  k = kernel.shape[0]
  x = jnp.pad(x, ((0, 0), tuple(padding[0]), tuple(padding[1]), (0, 0)))
  n, h, w, c = x.shape
  oh, ow = (h - k) // stride + 1, (w - k) // stride + 1
  out = None
  for i in range(k):
    for j in range(k):
      tap = jax.lax.slice(x, (0, i, j, 0),
                          (n, i + stride * (oh - 1) + 1,
                           j + stride * (ow - 1) + 1, c),
                          (1, stride, stride, 1)) * kernel[i, j, 0]
      out = tap if out is None else out + tap
  return out


class Conv(layers.Conv):
  """layers.Conv with its bias gradient summed by sum_rows (add_bias) and a
  depthwise conv (one filter per input channel) as depthwise_taps."""

  def convolve(self, x, kernel):
    c = x.shape[-1]
    if self.feature_group_count == c > 1 and self.strides[0] == self.strides[1]:
      return depthwise_taps(x, kernel, self.strides[0], self.padding)
    return super().convolve(x, kernel)

  def add_bias(self, y, bias):
    return add_bias(y, bias)


OPS = layers.Ops(conv=Conv, relu=relu, max_pool=max_pool)


def init_variables(model: nn.Module, input_shape, seed: int):
  """Variables for `model` drawn with numpy, leaf by leaf.

  Same distributions as the modules declare (He-normal kernels, N(0, 0.01)
  for fc_out, zero biases, unit BN scale/variance), but without running
  `model.init` through XLA: on this 2-core CPU jit-compiling GoogLeNet's
  init took 4 minutes and running it eagerly 1-2 (one small compile per
  parameter shape). Each leaf's generator is seeded by (seed, its path), so
  adding a layer does not change the others' initial values.
  """
  shapes = jax.eval_shape(
      lambda: model.init(jax.random.key(0), jnp.zeros(input_shape, jnp.float32)))

  def leaf(path, spec):
    keys = [getattr(k, "key", str(k)) for k in path]
    rng = np.random.default_rng([seed, zlib.crc32("/".join(keys).encode())])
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
