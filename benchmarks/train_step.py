"""Train-step throughput, posejax (JAX) against PyTorch, same process, same run.

    python -m benchmarks.train_step --model googlenet --image_size 224 \
        --batch 16 --json OUT [--accum K] [--steps N] [--repeats R]
        [--order interleaved|blocks] [--settle S]
        [--xla_flags "--xla_cpu_use_onednn=true"] [--dtype bfloat16]

One step = forward + backward + optimizer update of a full batch (`--batch`
images, split into `--accum` micro-batches whose gradients are summed before
the one update, as config.accum_steps does). The JAX side is the project's
own step: posejax.training.step.make_train_step over the experiment config
(configs/<model>pose.py, paper preset: SGD + momentum, weight decay,
per-layer rate multipliers, aux heads, non-finite guard), jitted as
step.compile_step does (the state donated). The PyTorch side is
benchmarks/torch_models.py's torchvision-layout network with the same pose
heads, SGD + momentum and weight decay, BatchNorm frozen as posejax
freezes it. Both run the models' variant="torchvision" layer layout, so the
FLOPs are the same.

The two sides alternate repeat by repeat (JAX, torch, JAX, torch, ...) so
that the machine's load, which other jobs share here, hits both alike; the
ratio of medians is the honest figure, absolute images/s are noisy. Each
repeat starts with --settle untimed steps: the first step after the other
side's repeat pays to fault memory back in (see main), which a training
process, running one framework step after step, never does. On an idle
machine `--order blocks` runs all of one side's repeats, then the other's,
with no such pauses (VGG16 needs it here: docs/performance.md). Writes
{"posejax_img_per_s", "pytorch_img_per_s", "ratio", ...} to --json.

XLA flags only take effect before jax initialises, so --xla_flags sets
XLA_FLAGS and jax is imported after argument parsing; benchmarks/xla_flags.py
runs one subprocess per flag set.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import platform
import statistics
import sys
import time

from posejax import shards  # no jax: XLA_FLAGS can still be set after it

MODELS = ("caffenet", "googlenet", "vgg16")
_CONFIGS = {"caffenet": "caffepose", "googlenet": "googlepose",
            "vgg16": "vggpose"}
_TORCH = {"caffenet": "alexnet", "googlenet": "googlenet", "vgg16": "vgg16"}


def cpu_info() -> dict:
  """Model name, cores, clock and the vector/matrix units lscpu reports."""
  info = {"model": platform.processor() or "unknown", "cores": os.cpu_count()}
  try:
    text = pathlib.Path("/proc/cpuinfo").read_text()
  except OSError:
    return info
  fields = {}
  for line in text.splitlines():
    if ":" in line:
      k, v = (s.strip() for s in line.split(":", 1))
      fields.setdefault(k, v)
  flags = set(fields.get("flags", "").split())
  info["model"] = fields.get("model name", info["model"])
  info["mhz"] = float(fields.get("cpu MHz", "0") or 0)
  info["units"] = sorted(f for f in flags if f.startswith(("avx512f", "avx512_bf16",
                                                           "amx", "avx2", "fma")))
  # FLOPs per cycle per core: two 512-bit FMA pipes (every AVX-512 Xeon since
  # Skylake-SP Gold 6xxx; an assumption under a hypervisor) = 2 x 16 x 2
  # fp32; AVX2 only: 2 x 8 x 2. AMX's TMUL does 1024 bf16 FMAs per cycle.
  fp32 = 64 if "avx512f" in flags else 32 if "fma" in flags else 8
  ghz = info["mhz"] / 1e3
  info["peak_fp32_gflops"] = round(info["cores"] * ghz * fp32, 1)
  if "amx_bf16" in flags:
    info["peak_bf16_amx_gflops"] = round(info["cores"] * ghz * 2048, 1)
  return info


# --------------------------------------------------------------- JAX side


def jax_step(args):
  """(run() -> blocks until one step is done, FLOPs per step, compile s)."""
  import importlib.util  # pylint: disable=g-import-not-at-top
  import jax
  import jax.numpy as jnp
  import numpy as np
  from posejax import geometry, models, train
  from posejax.models import backends
  from posejax.training import losses, optim
  from posejax.training import step as step_lib

  path = (pathlib.Path(__file__).resolve().parents[1] / "configs" /
          f"{_CONFIGS[args.model]}.py")
  spec = importlib.util.spec_from_file_location("bench_config", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  config = module.get_config("preset=paper")
  if args.xla_flags is None:  # the config's own flags, as posejax.train adds
    train.add_xla_flags(config.get("xla_flags", ""))
  config.model.variant = "torchvision"
  config.model.width = args.width
  config.data.crop = args.image_size
  config.batch_size = args.batch
  config.accum_steps = args.accum

  kind = losses.target_kind(config.loss)
  backend = backends.for_platform()
  model = models.build(config.model, kind, backend.ops)
  state, tx, sched = step_lib.init_state(
      config, model, backend,
      lambda p: optim.make(config.optim, p, 1000, max(config.total_steps, 1000)))
  step_fn = step_lib.make_train_step(config, kind, model, backend, tx, sched)
  if args.dtype == "bfloat16":
    step = jax.jit(_bf16_step(step_fn), donate_argnums=(0,))
  else:  # exactly what posejax.train runs
    mesh = jax.make_mesh((1,), ("data",), devices=jax.devices()[:1])
    step = step_lib.compile_step(config, kind, model, backend, tx, sched,
                                 mesh)[0]

  rng = np.random.default_rng(0)
  # Unit-scale inputs: at mean-subtracted pixel scale (std ~50) a from-
  # scratch GoogLeNet at the paper's rates diverges within a few steps, and
  # the timing should not be of inf/NaN arithmetic.
  images = jnp.asarray(rng.normal(0, 1, (args.batch, args.image_size,
                                          args.image_size, 3)), jnp.float32)
  labels = geometry.label_from_pose(geometry.random_rotations(args.batch, rng),
                                    rng.normal(0, 5, (args.batch, 3)))
  batch = {"image": images, "pose": jnp.asarray(labels, jnp.float32)}
  key = jax.random.key(0)

  t0 = time.perf_counter()
  compiled = step.lower(state, batch, key).compile()
  compile_s = time.perf_counter() - t0
  print(f"posejax: compiled in {compile_s:.1f} s", file=sys.stderr,
        flush=True)
  cost = compiled.cost_analysis()
  cost = cost[0] if isinstance(cost, (list, tuple)) else cost
  flops = float(cost.get("flops", 0.0)) if cost else 0.0
  holder = {"state": state}

  def run():
    holder["state"], metrics = compiled(holder["state"], batch, key)
    jax.block_until_ready(metrics)
    holder["loss"] = float(metrics["train/loss"])

  run.last_loss = lambda: holder.get("loss")
  return run, flops, compile_s


def _bf16_step(step_fn):
  """Mixed precision: the model computes in bf16, master weights stay fp32.

  Done by casting inside the traced step (params and images), so the
  gradient flows back through the casts into fp32 and the optimizer is
  untouched; the models pick their compute dtype from their inputs.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp
  from flax import linen as nn

  def wrapped(state, batch, rng):
    orig_apply = nn.Module.apply

    def apply_bf16(self, variables, *a, **kw):
      cast = jax.tree.map(lambda x: x.astype(jnp.bfloat16)
                          if jnp.issubdtype(x.dtype, jnp.floating) else x,
                          variables)
      a = tuple(x.astype(jnp.bfloat16) if hasattr(x, "astype") else x
                for x in a)
      out = orig_apply(self, cast, *a, **kw)
      return jax.tree.map(lambda x: x.astype(jnp.float32), out)

    nn.Module.apply = apply_bf16
    try:
      return step_fn(state, batch, rng)
    finally:
      nn.Module.apply = orig_apply

  return wrapped


# ------------------------------------------------------------- torch side


def torch_step(args, threads: int):
  import numpy as np  # pylint: disable=g-import-not-at-top
  import torch
  from torch import nn
  from benchmarks import torch_models

  torch.set_num_threads(threads)
  torch.manual_seed(0)
  head = (2048, 6)
  net = torch_models.MODELS[_TORCH[args.model]](pose_head=head)
  aux = None
  if args.model == "vgg16":
    # posejax's VGGPose has the paper's middle aux head after pool4.
    aux = torch_models.InceptionAux(512, pose_head=head)
  net.train()
  for m in net.modules():  # posejax freezes BN (running statistics)
    if isinstance(m, nn.BatchNorm2d):
      m.eval()
  params = list(net.parameters()) + (list(aux.parameters()) if aux else [])
  opt = torch.optim.SGD(params, lr=1e-6, momentum=0.9, weight_decay=5e-4)
  rng = np.random.default_rng(0)
  x = torch.from_numpy(rng.normal(0, 1, (args.batch, 3, args.image_size,
                                          args.image_size)).astype(np.float32))
  if args.channels_last:
    net = net.to(memory_format=torch.channels_last)
    x = x.contiguous(memory_format=torch.channels_last)
  y = torch.from_numpy(rng.normal(0, 5, (args.batch, 6)).astype(np.float32))
  micro = args.batch // args.accum

  def sq(pred, target):  # Caffe's EuclideanLoss, as the paper configs use
    return ((pred - target) ** 2).sum() / (2 * pred.shape[0])

  def forward(xb):
    if args.model == "googlenet":
      out, a1, a2, _ = net.forward_all(xb)
      return out, (a1, a2)
    if args.model == "vgg16":
      feats = xb
      for i, layer in enumerate(net.features):
        feats = layer(feats)
        if i == 23:  # pool4
          a1 = aux(feats)
      pre = net.classifier[:6](torch.flatten(net.avgpool(feats), 1))
      return net.classifier[6](pre), (a1,)
    return net(xb), ()

  def run():
    opt.zero_grad(set_to_none=True)
    total = 0.0
    for j in range(args.accum):
      xb, yb = x[j * micro:(j + 1) * micro], y[j * micro:(j + 1) * micro]
      with torch.autocast("cpu", dtype=torch.bfloat16,
                          enabled=args.dtype == "bfloat16"):
        out, auxes = forward(xb)
        loss = sq(out.float(), yb) + sum(0.3 * sq(a.float(), yb)
                                         for a in auxes)
      (loss / args.accum).backward()
      total += float(loss.detach())
    opt.step()
    holder["loss"] = total / args.accum

  holder = {}
  run.last_loss = lambda: holder.get("loss")
  return run


# ------------------------------------------------------------------ main


def _time(run, steps: int) -> float:
  t0 = time.perf_counter()
  for _ in range(steps):
    run()
  return (time.perf_counter() - t0) / steps


def parse_args(argv):
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--model", choices=MODELS, default="googlenet")
  p.add_argument("--image_size", type=int, default=224)
  p.add_argument("--batch", type=int, default=16,
                 help="images per optimizer step (split over --accum)")
  p.add_argument("--accum", type=int, default=1,
                 help="micro-batches per step (gradient accumulation)")
  p.add_argument("--steps", type=int, default=2, help="timed steps per repeat")
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--warmup", type=int, default=1)
  p.add_argument("--order", choices=("interleaved", "blocks"),
                 default="interleaved",
                 help="repeats alternate between the sides, or each side "
                 "runs all of its repeats in a row (blocks)")
  p.add_argument("--settle", type=int, default=1,
                 help="untimed steps before each repeat of each side (0: "
                 "the method before d00b1b7)")
  p.add_argument("--threads", type=int, default=os.cpu_count(),
                 help="torch threads (XLA's CPU pool uses every core)")
  p.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32")
  p.add_argument("--width", type=float, default=1.0,
                 help="channel width multiplier (tests; JAX side only)")
  p.add_argument("--xla_flags", default=None,
                 help="XLA_FLAGS for this run (set before jax starts); "
                 "default: the config's xla_flags, as posejax.train runs")
  p.add_argument("--channels_last", action="store_true",
                 help="torch in NHWC (channels_last) memory format")
  p.add_argument("--skip_torch", action="store_true")
  p.add_argument("--skip_jax", action="store_true")
  p.add_argument("--json", type=pathlib.Path, default=None)
  args = p.parse_args(argv)
  if args.accum < 1 or args.batch % args.accum:
    p.error(f"--batch {args.batch} is not a multiple of --accum {args.accum}")
  if args.steps < 1 or args.repeats < 1:
    p.error("--steps and --repeats must be >= 1")
  if args.settle < 0 or args.warmup < 0:
    p.error("--settle and --warmup must be >= 0")
  if args.skip_torch and args.skip_jax:
    p.error("nothing to run: both --skip_torch and --skip_jax")
  if args.width != 1.0 and not args.skip_torch:
    p.error("--width: the PyTorch reference is full width only; add "
            "--skip_torch")
  return args


def main(argv=None) -> int:
  args = parse_args(argv)
  if args.xla_flags is not None:
    os.environ["XLA_FLAGS"] = args.xla_flags
  cpu = cpu_info()
  sides = {}
  flops, compile_s = 0.0, None
  try:
    if not args.skip_jax:
      sides["posejax"], flops, compile_s = jax_step(args)
    if not args.skip_torch:
      sides["pytorch"] = torch_step(args, args.threads)
  except Exception as e:  # a flag XLA rejects, a shape that does not fit
    print(f"error: {args.model}: {type(e).__name__}: {e}", file=sys.stderr)
    return 1
  times = {name: [] for name in sides}
  if args.order == "interleaved":  # JAX, torch, JAX, ...: the same load
    order = [(r, name) for r in range(args.repeats) for name in sides]
  else:  # every repeat of one side, then the other's: no pauses between
    order = [(r, name) for name in sides for r in range(args.repeats)]
  for r, name in order:
    run = sides[name]
    if r == 0:
      for _ in range(args.warmup):
        run()
    # Why settle: the first step after the other side's repeat can run
    # much slower: VGG16's JAX step after a torch step took 15 s (14.7 s of
    # it system time) against 7 s after its own step. This KVM guest
    # reports freed memory to its host (virtio balloon free page
    # reporting), the likely cause. A training process never alternates.
    for _ in range(args.settle):
      run()
    times[name].append(_time(run, args.steps))
    print(f"repeat {r + 1}/{args.repeats} {name}: {times[name][-1]:.3f} "
          "s/step", file=sys.stderr, flush=True)
  out = {"model": args.model, "image_size": args.image_size,
         "batch": args.batch, "accum": args.accum, "dtype": args.dtype,
         "steps": args.steps, "repeats": args.repeats,
         "settle": args.settle, "order": args.order,
         "xla_flags": os.environ.get("XLA_FLAGS", ""),
         "channels_last": args.channels_last,
         "threads": args.threads, "cpu": cpu, "flops_per_step": flops,
         "jax_compile_s": compile_s,
         "load_avg": list(os.getloadavg())}
  for name, ts in times.items():
    med = statistics.median(ts)
    # Recorded, not enforced: a non-finite loss means the timing may be of
    # inf/NaN arithmetic (the step's guard still runs the full compute).
    out[f"{name}_last_loss"] = sides[name].last_loss()
    out[f"{name}_step_s"] = ts
    out[f"{name}_img_per_s"] = args.batch / med
    out[f"{name}_gflops"] = flops / med / 1e9 if flops else None
  if len(times) == 2:
    out["ratio"] = out["posejax_img_per_s"] / out["pytorch_img_per_s"]
    # Per-repeat ratios show the spread the shared machine adds.
    out["ratio_per_repeat"] = [p_ / j for j, p_ in zip(times["posejax"],
                                                       times["pytorch"])]
  peak = cpu.get("peak_fp32_gflops")
  print(f"{cpu['model']}, {cpu['cores']} cores, peak fp32 ~{peak} GFLOP/s; "
        f"load {out['load_avg'][0]:.1f}")
  print(f"{args.model} {args.image_size}px batch {args.batch} "
        f"(accum {args.accum}) {args.dtype}  XLA_FLAGS={out['xla_flags']!r}")
  print(f"{'side':8s} {'img/s':>8s} {'step s (median)':>16s} {'GFLOP/s':>8s}")
  for name in times:
    g = out[f"{name}_gflops"]
    print(f"{name:8s} {out[f'{name}_img_per_s']:8.2f} "
          f"{statistics.median(times[name]):16.3f} "
          f"{g if g is None else round(g, 1)!s:>8s}")
  if "ratio" in out:
    print(f"ratio posejax/pytorch {out['ratio']:.2f} (per repeat "
          f"{', '.join(f'{r:.2f}' for r in out['ratio_per_repeat'])})")
  if args.json:
    args.json.parent.mkdir(parents=True, exist_ok=True)
    shards.write_json_atomic(args.json, out)
  return 0


if __name__ == "__main__":
  sys.exit(main())
