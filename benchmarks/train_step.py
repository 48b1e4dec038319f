"""Images/s of one train step (forward + backward + update), posejax vs PyTorch.

    python -m benchmarks.train_step --model googlenet --image_size 224 --batch 16 \
        [--accum 1] [--width 1.0] [--steps 5] [--json OUT]

posejax runs the real train step (posejax.train.compile_step: loss over every
head, SGD momentum, NaN guard) on the torchvision variant; PyTorch runs the
same architecture (benchmarks/torch_models.py, pose heads, SGD momentum) in
the same process on the same CPU. PyTorch is skipped below width 1 (the
reference models have torchvision's widths only). Writes
{"posejax_img_per_s", "pytorch_img_per_s", "ratio", ...} to --json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

CONFIGS = {"caffenet": "caffepose", "googlenet": "googlepose",
           "vgg16": "vggpose"}
TORCH = {"caffenet": "alexnet", "googlenet": "googlenet", "vgg16": "vgg16"}


def bench_jax(model_name, size, batch, accum, width, steps, warmup=1):
  import jax  # pylint: disable=g-import-not-at-top
  from posejax import configlib, losses, models, optim, train  # pylint: disable=g-import-not-at-top
  preset = "paper" if width == 1.0 else "demo"
  config = configlib.load(
      f"configs/{CONFIGS[model_name]}.py:preset={preset}",
      [("data.crop", str(size)), ("batch_size", str(batch)),
       ("accum_steps", str(accum)), ("model.width", str(width)),
       ("model.variant", "torchvision"), ("model.normalize_targets", "false")])
  model = models.build(config.model, losses.target_kind(config.loss))
  t0 = time.time()
  state, tx, sched = train.init_state(
      config, model, lambda p: optim.make(config.optim, p, 100), 100)
  mesh = jax.make_mesh((len(jax.devices()),), ("data",),
                       axis_types=(jax.sharding.AxisType.Auto,))
  step, repl, data = train.compile_step(config, model, tx, sched, mesh)
  state = jax.device_put(state, repl)
  rng = np.random.default_rng(0)
  batch_np = {"image": rng.normal(size=(batch, size, size, 3)).astype(np.float32),
              "pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0],
                                       np.float32), (batch, 1))}
  key = jax.device_put(jax.random.key_data(jax.random.key(0)), repl)
  put = lambda: {k: jax.device_put(v, data) for k, v in batch_np.items()}
  for _ in range(warmup):
    state, m = step(state, put(), key)
  jax.block_until_ready(m)
  compile_s = time.time() - t0
  t = time.time()
  for _ in range(steps):
    state, m = step(state, put(), key)
  jax.block_until_ready(m)
  dt = (time.time() - t) / steps
  return batch / dt, compile_s


def bench_torch(model_name, size, batch, accum, steps, warmup=1):
  import torch  # pylint: disable=g-import-not-at-top
  from benchmarks import torch_models  # pylint: disable=g-import-not-at-top
  model = torch_models.MODELS[TORCH[model_name]](pose_head=(2048, 6)).train()
  opt = torch.optim.SGD(model.parameters(), lr=1e-6, momentum=0.9)
  x = torch.randn(batch, 3, size, size)
  y = torch.zeros(batch, 6)
  micro = batch // accum

  def one():
    opt.zero_grad()
    for j in range(accum):
      xb, yb = x[j * micro:(j + 1) * micro], y[j * micro:(j + 1) * micro]
      if model_name == "googlenet":
        out, a1, a2, _ = model.forward_all(xb)
        loss = sum(w * ((o - yb) ** 2).sum() / (2 * micro)
                   for w, o in ((1.0, out), (0.3, a1), (0.3, a2)))
      else:
        loss = ((model(xb) - yb) ** 2).sum() / (2 * micro)
      (loss / accum).backward()
    opt.step()

  for _ in range(warmup):
    one()
  t = time.time()
  for _ in range(steps):
    one()
  return batch / ((time.time() - t) / steps)


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m benchmarks.train_step")
  p.add_argument("--model", required=True, choices=sorted(CONFIGS))
  p.add_argument("--image_size", type=int, default=224)
  p.add_argument("--batch", type=int, default=16)
  p.add_argument("--accum", type=int, default=1)
  p.add_argument("--width", type=float, default=1.0)
  p.add_argument("--steps", type=int, default=5)
  p.add_argument("--json")
  a = p.parse_args(argv)
  jax_ips, compile_s = bench_jax(a.model, a.image_size, a.batch, a.accum,
                                 a.width, a.steps)
  torch_ips = (bench_torch(a.model, a.image_size, a.batch, a.accum, a.steps)
               if a.width == 1.0 else None)
  out = {"model": a.model, "image_size": a.image_size, "batch": a.batch,
         "accum": a.accum, "width": a.width, "steps": a.steps,
         "posejax_img_per_s": jax_ips, "posejax_compile_s": compile_s,
         "pytorch_img_per_s": torch_ips,
         "ratio": jax_ips / torch_ips if torch_ips else None,
         "xla_flags": os.environ.get("XLA_FLAGS", ""),
         "machine": f"{platform.processor() or platform.machine()}, "
                    f"{os.cpu_count()} cpus"}
  print(f"| {a.model} | {a.image_size} | {a.batch}x{a.accum} | {a.width} | "
        f"{jax_ips:.1f} | {torch_ips if torch_ips is None else f'{torch_ips:.1f}'} | "
        f"{out['ratio'] if out['ratio'] is None else f'{out[\"ratio\"]:.2f}'} |")
  if a.json:
    with open(a.json, "w") as f:
      json.dump(out, f, indent=2)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
