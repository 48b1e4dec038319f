"""Where one posejax train step spends its time, op by op (XLA:CPU).

    python -m benchmarks.profile_step --model vgg16 --batch 16 [--top 25]
        [--steps 2] [--xla_flags "..."] [--dump_hlo DIR] [--json OUT]

Builds exactly the step benchmarks.train_step times (the experiment config
at the paper preset, torchvision layout, the config's XLA flags unless
--xla_flags is given), traces --steps steps with jax.profiler, reads the
trace back with jax.profiler.ProfileData and sums each XLA op's events
(fusions, convolutions, dots, ...) over the CPU planes. Prints the top ops
in ms per step with their share of the traced time; --dump_hlo DIR also
writes the optimized HLO so an op name can be matched to what it computes.
Each op's event lasts from its start to its end on the thread that ran
it, so ops that ran at the same time on the two threads both count: op
time over wall time ("ops overlapping") says how much ran concurrently.
Eigen's convolutions complete asynchronously: the trace marks their end
("end: convolution.N") and their compute lies in no op's event, so a
conv-heavy step shows wall time that no op covers.
"""

from __future__ import annotations

import argparse
import collections
import os
import pathlib
import re
import sys
import tempfile
import time

from benchmarks import train_step
from posejax import shards  # no jax: XLA_FLAGS can still be set


# Umbrella events around the ops (the executor's own span and its waits, the
# thread pool's), and the whole-program event: not ops.
_NOT_OPS = ("ThunkExecutor", "SlinkyThreadPool", "jit_", "PjitFunction", "$")


def describe_ops(dump_dir: pathlib.Path) -> dict[str, str]:
  """op name -> 'shape  jax op' from the largest optimized HLO in a dump."""
  files = sorted(dump_dir.glob("*after_optimizations.txt"),
                 key=lambda f: f.stat().st_size)
  if not files:
    return {}
  described = {}
  for line in files[-1].read_text().splitlines():
    m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (\S+(?: \S+)?)", line)
    if not m:
      continue
    shape = m.group(2).split("{")[0]
    where = re.search(r'op_name="([^"]+)"', line)
    jax_op = where.group(1).split("/")[-1] if where else ""
    described.setdefault(m.group(1), f"{shape} {jax_op}".strip())
  return described


def op_kind(name: str) -> str:
  """'multiply_reduce_fusion.59' -> 'reduce fusion': ops grouped by kind."""
  base = re.sub(r"\.\d+$", "", name)
  for key, kind in (("ynn_fusion", "ynn fusion (dot/conv)"),
                    ("xnn_fusion", "xnn fusion"), ("reduce-window",
                                                   "reduce-window"),
                    ("reduce_fusion", "reduce fusion"),
                    ("select_and_scatter", "select-and-scatter"),
                    ("convolution", "convolution (Eigen)"),
                    ("dot", "dot (Eigen)"), ("transpose", "transpose"),
                    ("copy", "copy")):
    if key in base:
      return kind
  return "other fusion" if "fusion" in base else base


def op_times(trace_dir: pathlib.Path) -> dict[str, float]:
  """Summed event duration (ns) per op name over every plane of a trace."""
  from jax.profiler import ProfileData  # pylint: disable=g-import-not-at-top
  files = sorted(trace_dir.rglob("*.xplane.pb"))
  if not files:
    raise FileNotFoundError(f"{trace_dir}: jax.profiler wrote no .xplane.pb")
  totals = collections.Counter()
  data = ProfileData.from_file(str(files[-1]))
  for plane in data.planes:
    for line in plane.lines:
      # XLA:CPU's thunk executor names one event per op; the Python and
      # TraceMe lines (and the whole-program event) are not ops.
      if "python" in line.name.lower():
        continue
      for event in line.events:
        name = event.name
        if name.startswith(_NOT_OPS):
          continue
        totals[name] += event.duration_ns
  return dict(totals)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--model", choices=train_step.MODELS, default="vgg16")
  p.add_argument("--image_size", type=int, default=224)
  p.add_argument("--batch", type=int, default=16)
  p.add_argument("--accum", type=int, default=1)
  p.add_argument("--width", type=float, default=1.0)
  p.add_argument("--steps", type=int, default=2, help="traced steps")
  p.add_argument("--top", type=int, default=25)
  p.add_argument("--xla_flags", default=None)
  p.add_argument("--dump_hlo", type=pathlib.Path, default=None)
  p.add_argument("--json", type=pathlib.Path, default=None)
  args = p.parse_args(argv)
  if args.xla_flags is not None:
    os.environ["XLA_FLAGS"] = args.xla_flags
  if args.dump_hlo:  # beside the config's flags, which jax_step appends
    os.environ["XLA_FLAGS"] = (f"{os.environ.get('XLA_FLAGS', '')} "
                               f"--xla_dump_to={args.dump_hlo} "
                               "--xla_dump_hlo_as_text").strip()
  step_args = train_step.parse_args([
      "--model", args.model, "--image_size", str(args.image_size),
      "--batch", str(args.batch), "--accum", str(args.accum),
      "--width", str(args.width), "--skip_torch"])
  step_args.xla_flags = args.xla_flags
  import jax  # pylint: disable=g-import-not-at-top
  run, flops, _ = train_step.jax_step(step_args)
  run()  # warm-up outside the trace
  t0 = time.perf_counter()
  run()
  wall = time.perf_counter() - t0
  with tempfile.TemporaryDirectory() as tmp:
    with jax.profiler.trace(tmp):
      for _ in range(args.steps):
        run()
    totals = op_times(pathlib.Path(tmp))
  grand = sum(totals.values())
  rows = sorted(totals.items(), key=lambda kv: -kv[1])
  print(f"{args.model} {args.image_size}px batch {args.batch} "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}: "
        f"{grand / 1e6 / args.steps:.0f} ms op time per step "
        f"({flops / 1e9:.0f} GFLOP), {wall:.2f} s wall per step untraced: "
        f"{grand / 1e9 / args.steps / wall:.1f} ops overlapping on average")
  described = describe_ops(args.dump_hlo) if args.dump_hlo else {}
  print(f"{'op':28s} {'ms/step':>9s} {'share':>6s}  what")
  for name, ns in rows[:args.top]:
    print(f"{name[:28]:28s} {ns / 1e6 / args.steps:9.1f} "
          f"{100 * ns / grand:5.1f}%  {described.get(name, '')[:90]}")
  kinds = collections.Counter()
  for name, ns in rows:
    kinds[op_kind(name)] += ns
  print(f"\n{'kind':28s} {'ms/step':>9s} {'share':>6s}")
  for kind, ns in kinds.most_common(12):
    print(f"{kind[:28]:28s} {ns / 1e6 / args.steps:9.1f} "
          f"{100 * ns / grand:5.1f}%")
  if args.json:
    out = {"model": args.model, "batch": args.batch, "steps": args.steps,
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "op_ms_per_step": {k: v / 1e6 / args.steps for k, v in rows}}
    shards.write_json_atomic(args.json, out)
  return 0


if __name__ == "__main__":
  sys.exit(main())
