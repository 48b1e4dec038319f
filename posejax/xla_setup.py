"""XLA CPU flags measured to speed up the train step; import before jax runs.

    import posejax.xla_setup  # noqa: F401  (first, before any jax computation)

XLA reads XLA_FLAGS once, when jax creates its backend, so this has to run
before the first jax computation (importing jax itself is fine). It adds
`--xla_cpu_use_onednn=true` unless XLA_FLAGS already says something about
oneDNN, so a user's own setting always wins. Measured on this project's
2-core Xeon (docs/performance.md, benchmarks.train_step, same-run PyTorch
control): VGG16 fp32 train step at 224 / batch 16 went from 0.50x to
~0.9x PyTorch, CaffeNet from 1.07x to 1.45x. The flag only touches XLA's
CPU backend, so it does nothing on a GPU run.
POSEJAX_NO_XLA_SETUP=1 turns this off (for benchmarking the default).
"""

from __future__ import annotations

import os

FLAGS = ("--xla_cpu_use_onednn=true",)


def configure(environ=os.environ) -> str:
  """Adds FLAGS to XLA_FLAGS (unless overridden); returns the new value."""
  current = environ.get("XLA_FLAGS", "")
  if environ.get("POSEJAX_NO_XLA_SETUP"):
    return current
  extra = [f for f in FLAGS if f.split("=")[0] not in current]
  if extra:
    environ["XLA_FLAGS"] = " ".join([current] + extra).strip()
  return environ.get("XLA_FLAGS", "")


configure()
