"""Which forms of the layers and of the train step a backend runs: the one
place posejax chooses between the plain forms and XLA:CPU's.

    backend = backends.for_platform()          # jax.default_backend()'s
    model = models.build(config.model, kind, backend.ops)
    variables = backend.init_variables(model, (1, 224, 224, 3), seed)

The families (caffenet, googlenet, vgg, efficientnet) are written with the
plain flax forms (layers.PLAIN) and never import posejax.models.xla_cpu;
the trainer and the predictor ask this module for a Backend and build the
model with its `ops`. On the CPU that is XLA:CPU's forms, each the same
computation in a form XLA's CPU backend runs several times faster
(xla_cpu, docs/performance.md). On a GPU or TPU every one is its plain
form: nn.max_pool's reduce_window, jnp.sum, nn.relu, y + bias and no
conditional, because a conditional there syncs with the host and cuDNN and
XLA:GPU fuse the plain ops well. POSEJAX_PLAIN_XLA=1 takes the plain forms
on the CPU too (a test or a benchmark comparing the two).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable

import jax

from posejax.models import layers, xla_cpu


@dataclasses.dataclass(frozen=True)
class Backend:
  """The forms one backend runs.

  ops: the models' layers (layers.Ops). init_variables(model, input_shape,
  seed): the model's initial variables (numpy's on both, see PLAIN). sum_rows(x): the sum over every
  axis but the last (the gradient norm's sums). after(x, tree): x, once
  every leaf of tree is computed (orders the accumulated micro-batches).
  conditional_update: the guarded optimizer update as a conditional rather
  than wheres (training.step.update_if).
  """
  name: str
  ops: layers.Ops
  init_variables: Callable
  sum_rows: Callable
  after: Callable
  conditional_update: bool


# Both draw the initial variables with numpy (xla_cpu.init_variables): it
# exists for XLA:CPU's compile time, and on every platform it gives a seed
# the same weights, so a GPU run starts where the CPU run of its config did.
PLAIN = Backend(
    name="plain", ops=layers.PLAIN, init_variables=xla_cpu.init_variables,
    sum_rows=lambda x: x.reshape(-1, x.shape[-1]).sum(0),
    after=lambda x, tree: x, conditional_update=False)

XLA_CPU = Backend(
    name="xla_cpu", ops=xla_cpu.OPS, init_variables=xla_cpu.init_variables,
    sum_rows=xla_cpu.sum_rows, after=xla_cpu.after, conditional_update=True)


def for_platform(platform: str | None = None) -> Backend:
  """XLA_CPU on the CPU (PLAIN there with POSEJAX_PLAIN_XLA=1), PLAIN
  elsewhere."""
  platform = platform or jax.default_backend()
  if platform == "cpu" and os.environ.get("POSEJAX_PLAIN_XLA", "") != "1":
    return XLA_CPU
  return PLAIN
