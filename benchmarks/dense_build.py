"""The dense build's time per surface, side by side: python -m benchmarks.dense_build.

    python -m benchmarks.dense_build --scene_dir data/stadium [--preset demo]
        [--surfaces views,fused] [--json OUT]

Builds the scene's dense model once per surface (DenseConfig.surface) in a
scratch copy of the scene dir (its files linked, not copied), one after the
other in this process, and reports each build's stages (load, stereo, mesh,
write) and the ratio of every total to the first surface's. The stereo is
the same computation for both, so the ratio is what the surface costs on
this machine in this run; absolute seconds move with the CPU and the load.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import sys
import tempfile
import time

from posejax.synth import dense


def build_times(scene_dir, preset: str, surfaces) -> dict:
  scene_dir = pathlib.Path(scene_dir).resolve()
  out = {"scene_dir": str(scene_dir), "preset": preset, "builds": {}}
  with tempfile.TemporaryDirectory() as tmp:
    for surface in surfaces:
      copy = pathlib.Path(tmp) / surface
      copy.mkdir()
      for item in scene_dir.iterdir():
        if item.name not in ("dense", "dense.lock", "synth", "fidelity"):
          (copy / item.name).symlink_to(item)
      cfg = dense.override(dense.PRESETS[preset], [f"surface={surface}"])
      t0 = time.perf_counter()
      model = dense.build(copy, cfg, progress=False)
      total = time.perf_counter() - t0
      out["builds"][surface] = {"total_s": total,
                                "stages_s": model.meta["timings_s"],
                                "faces": model.num_faces,
                                "fused": model.meta.get("fused")}
  first = out["builds"][surfaces[0]]["total_s"]
  out["ratio_to_" + surfaces[0]] = {
      s: b["total_s"] / first for s, b in out["builds"].items()}
  return out


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m benchmarks.dense_build",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--preset", default="demo", choices=sorted(dense.PRESETS))
  parser.add_argument("--surfaces", default="views,fused")
  parser.add_argument("--json", help="write the result here")
  args = parser.parse_args(argv)
  surfaces = args.surfaces.split(",")
  bad = [s for s in surfaces if s not in dense.SURFACES]
  if bad:
    print(f"error: --surfaces {bad}: use {dense.SURFACES}", file=sys.stderr)
    return 2
  try:
    result = build_times(args.scene_dir, args.preset, surfaces)
  except dense.DenseError as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  result["cpu"] = platform.processor() or platform.machine()
  print("| surface | total s | load | stereo | mesh | write | faces | "
        f"x {surfaces[0]} |\n|---|---|---|---|---|---|---|---|")
  ratios = result["ratio_to_" + surfaces[0]]
  for s, b in result["builds"].items():
    st = b["stages_s"]
    print(f"| {s} | {b['total_s']:.1f} | {st['load']:.1f} | "
          f"{st['stereo']:.1f} | {st['mesh']:.1f} | {st['write']:.1f} | "
          f"{b['faces']} | {ratios[s]:.2f} |")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(result, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
