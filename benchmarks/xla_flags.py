"""XLA CPU flag sweep over the train-step benchmark, one subprocess per set.

    python -m benchmarks.xla_flags --model vgg16 --batch 16 --json OUT \
        [--sets baseline,onednn,...] [--steps 2 --repeats 3]

XLA reads XLA_FLAGS once, when jax initialises its backend, so every flag
set runs `python -m benchmarks.train_step --xla_flags ...` in a fresh
process; each of those runs PyTorch interleaved with JAX, so every row
carries its own same-run ratio (the fair comparison on a shared machine:
PyTorch is the control that absorbs the load). A set that XLA rejects
(an unknown flag aborts the process) is reported as failed, not skipped.
Writes {"rows": [{"set", "xla_flags", "ratio", "posejax_img_per_s",
"pytorch_img_per_s", "rc", "error"}, ...]} to --json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile

# The CPU flags jaxlib 0.10.2 knows (found in libjax_common.so's strings)
# that could change convolution / matmul speed.
SETS = {
    "baseline": "",
    "onednn": "--xla_cpu_use_onednn=true",
    "onednn_fusions": "--xla_cpu_use_onednn=true "
                      "--xla_cpu_experimental_onednn_fusion_type=dot,eltwise",
    "onednn_custom_call": "--xla_cpu_use_onednn=true "
                          "--xla_cpu_experimental_onednn_custom_call=true",
    "no_xnnpack": "--xla_cpu_use_xnnpack=false",  # on by default
    "xnn_dot_fusion": "--xla_cpu_experimental_xnn_fusion_type=dot,eltwise",
    "xnn_graph_greedy": "--xla_cpu_experimental_xnn_graph_fusion_mode="
                        "XNN_GRAPH_FUSION_MODE_GREEDY",
    "ynn_dot_fusion": "--xla_cpu_experimental_ynn_fusion_type=dot",
    "ynn_dot_reduce": "--xla_cpu_experimental_ynn_fusion_type=dot,reduce",
    "ynn_dot_conv": "--xla_cpu_experimental_ynn_fusion_type="
                    "dot,individual_convolution",
    "ynn_dot_vector512": "--xla_cpu_experimental_ynn_fusion_type=dot "
                         "--xla_cpu_prefer_vector_width=512",
    "fast_runtime": "--xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_RUNTIME",
    "vector512": "--xla_cpu_prefer_vector_width=512",
    "fast_math": "--xla_cpu_enable_fast_math=true",
    "no_eigen_mt": "--xla_cpu_multi_thread_eigen=false",
}


def run_set(name: str, flags: str, args, extra) -> dict:
  with tempfile.TemporaryDirectory() as tmp:
    out = pathlib.Path(tmp) / "row.json"
    cmd = [sys.executable, "-m", "benchmarks.train_step", "--model",
           args.model, "--image_size", str(args.image_size), "--batch",
           str(args.batch), "--accum", str(args.accum), "--steps",
           str(args.steps), "--repeats", str(args.repeats),
           f"--xla_flags={flags}", "--json", str(out)] + extra
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    row = {"set": name, "xla_flags": flags, "rc": proc.returncode}
    if proc.returncode == 0 and out.exists():
      data = json.loads(out.read_text())
      for k in ("ratio", "posejax_img_per_s", "pytorch_img_per_s",
                "posejax_gflops", "jax_compile_s", "ratio_per_repeat",
                "posejax_step_s", "pytorch_step_s", "load_avg"):
        row[k] = data.get(k)
    else:
      tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
      row["error"] = " | ".join(tail)[-500:]
  return row


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--model", default="vgg16")
  p.add_argument("--image_size", type=int, default=224)
  p.add_argument("--batch", type=int, default=16)
  p.add_argument("--accum", type=int, default=1)
  p.add_argument("--steps", type=int, default=2)
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--sets", default=",".join(SETS),
                 help=f"comma-separated, of: {', '.join(SETS)}")
  p.add_argument("--set", action="append", default=[], metavar="NAME=FLAGS",
                 help="a flag set of one's own (repeatable), run after --sets")
  p.add_argument("--json", type=pathlib.Path, default=None)
  args, extra = p.parse_known_args(argv)
  sets = dict(SETS)
  names = []
  for item in args.sets.split(","):
    if item:
      names.append(item)
  for item in args.set:
    name, _, flags = item.partition("=")
    sets[name] = flags
    names.append(name)
  unknown = [s for s in names if s not in sets]
  if unknown:
    p.error(f"unknown --sets {', '.join(unknown)}; choose from "
            f"{', '.join(SETS)}")
  rows = []
  print(f"{'set':20s} {'ratio':>6s} {'jax img/s':>10s} {'torch img/s':>12s}")
  for name in names:
    row = run_set(name, sets[name], args, extra)
    rows.append(row)
    if row["rc"] == 0:
      cells = [row.get(k) for k in ("ratio", "posejax_img_per_s",
                                    "pytorch_img_per_s")]
      print(f"{name:20s} " + " ".join(
          f"{'-' if v is None else f'{v:.2f}':>{w}s}"
          for v, w in zip(cells, (6, 10, 12))), flush=True)
    else:
      print(f"{name:20s} failed (rc {row['rc']}): {row['error']}", flush=True)
  if args.json:
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_name(args.json.name + ".tmp")
    tmp.write_text(json.dumps({"model": args.model, "batch": args.batch,
                               "image_size": args.image_size,
                               "accum": args.accum, "rows": rows},
                              indent=1) + "\n")
    tmp.replace(args.json)
  return 0 if all(r["rc"] == 0 for r in rows if r["set"] == "baseline") else 1


if __name__ == "__main__":
  sys.exit(main())
