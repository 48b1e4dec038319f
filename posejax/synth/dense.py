"""A dense textured model of a scene from its train frames, on any JAX device.

The paper rendered a dense PMVS model; pycolmap's CPU wheel has no dense
stereo, so this module builds one itself (docs/synthesis.md):

1. plane-sweep stereo per train frame against its best-overlapping
   neighbours: zero-mean NCC over a small window, the best half of the
   neighbours that see the pixel (robust to occlusion), winner-take-all
   over fronto-parallel and ground-parallel planes with a parabolic
   sub-plane refinement;
2. geometric consistency: a depth survives where it reprojects through
   enough neighbours' depth maps and back to the same pixel;
3. a mesh per frame from its filtered depth grid (enclosed holes on one
   plane filled, depth_fill.fill_planar), textured with the frame itself, with
   pixels that earlier frames already explain dropped so the union stays
   near the face budget; plus a fused coloured point cloud.

Texturing with the frames keeps photographic detail while the geometry stays
coarse enough to rasterize at >= 40 images/s on a 2-core llvmpipe (with
DenseModel.pyrender_scene's spatial clusters and `cull`, which hides the
clusters outside the view). The heavy steps (sweep, consistency) are jitted
JAX, so they run unchanged on a GPU.

Steps 1 and 2 are posejax.synth.stereo (on stereo_views.Views), the clean-up
before meshing posejax.synth.depth_fill, step 3 posejax.synth.meshing (or
the fused surface, posejax.synth.fusion), and the built model
posejax.synth.dense_model; this module builds, stores and loads it.

`python -m posejax.synth.dense --scene_dir D [--preset demo]` writes
`<scene_dir>/dense/` (model.npz, textures/, points.ply, dense.json last).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import shutil
import sys
import time

import jax
import numpy as np
from PIL import Image

from posejax import atomic, configlib, ply, shards
from posejax.scene import labels
from posejax.synth import depth_fill, fusion, meshing, stereo, stereo_views
from posejax.synth.dense_config import DenseConfig, DenseError
from posejax.synth.dense_model import DenseModel, pack

FORMAT = "posejax-dense/1"
SURFACES = ("views", "fused")  # DenseConfig.surface


PRESETS = {
    "tiny": DenseConfig(long_side=64, num_depths=24, ground_planes=12,
                        num_sources=3,
                        check_views=4, max_faces=20_000, texture_short=128,
                        fill_px=3, max_points=50_000),
    "demo": DenseConfig(),
    "gpu": DenseConfig(),  # the gpu preset renders the demo capture's model
    "paper": DenseConfig(long_side=320, num_depths=128, ground_planes=64,
                         num_sources=6,
                         check_views=8, min_consistent=2, max_faces=300_000,
                         texture_short=768, fill_px=6),
}


def dense_dir(scene_dir) -> pathlib.Path:
  return pathlib.Path(scene_dir) / "dense"


def is_built(scene_dir) -> bool:
  return (dense_dir(scene_dir) / "dense.json").exists()


def load(scene_dir) -> DenseModel:
  root = dense_dir(scene_dir)
  meta_path = root / "dense.json"
  if not meta_path.exists():
    raise DenseError(f"{meta_path}: no complete dense model (run "
                     f"python -m posejax.synth.dense --scene_dir {scene_dir})")
  try:
    meta = atomic.checked(json.loads(meta_path.read_text()), meta_path,
                          DenseError)
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise DenseError(f"{meta_path}: not valid JSON ({e}); rebuild it with "
                     "python -m posejax.synth.dense") from None
  for name, want in meta.get("files_sha256", {}).items():
    if shards.file_sha256(root / name) != want:
      raise DenseError(f"{root / name}: its checksum differs from the one "
                       f"{meta_path.name} recorded (corrupt); rebuild the "
                       "dense model (delete the dense/ folder and rerun "
                       "synthesize)")
  if meta.get("format") != FORMAT:
    raise DenseError(f"{meta_path}: format {meta.get('format')!r}, expected "
                     f"{FORMAT!r}")
  with np.load(root / "model.npz") as z:
    arrays = {k: z[k] for k in z.files}
  xyz, rgb = ply.read_points(root / "points.ply", error=DenseError)
  surface = {k: arrays[k] for k in ("surface_vertices", "surface_faces",
                                     "surface_views", "view_r_wc", "view_p")
             if k in arrays}
  if "surface_views" not in surface:
    surface = {}
  return DenseModel(root, [str(n) for n in arrays["names"]],
                    arrays["vertices"], arrays["uv"], arrays["faces"],
                    arrays["vert_start"], arrays["face_start"], xyz, rgb, meta,
                    surface)


def build(scene_dir, cfg: DenseConfig, progress=True) -> DenseModel:
  """Builds <scene_dir>/dense/ from the train frames; returns the model.

  Written into a folder of this process (dense.tmp-<pid>-...) and renamed,
  so an interrupted build leaves nothing that looks complete.
  """
  scene_dir = pathlib.Path(scene_dir)
  if cfg.surface not in SURFACES:
    raise DenseError(f"surface {cfg.surface!r}: use one of {SURFACES}")
  t0 = time.perf_counter()
  views = stereo_views.load_views(scene_dir, cfg.long_side)
  points = None
  if (scene_dir / "points.ply").exists():
    points = ply.read_points(scene_dir / "points.ply",
                             error=DenseError)[0]
  t_load = time.perf_counter()
  raw, filtered = stereo.stereo_depths(views, cfg, points, progress)
  t_stereo = time.perf_counter()
  filled = np.stack([depth_fill.fill_holes(depth_fill.median3(d), cfg.fill_px)
                     for d in filtered])
  depths = np.stack([depth_fill.fill_planar(d, cfg.plane_fill_tol,
                                            cfg.plane_fill_max)
                     for d in filled])
  fused, surface = None, {}
  if cfg.surface == "fused":
    # One surface for all views: nothing to dedupe, no grid stride.
    meshes, surface, fused = fusion.fused_meshes(views, depths, cfg, progress)
    keep, stride = np.zeros(depths.shape, bool), 0
  else:
    keep, meshes, stride = meshing.view_meshes(views, depths, cfg, progress)
  t_mesh = time.perf_counter()

  tmp = atomic.tmp_path(scene_dir / "dense")
  (tmp / "textures").mkdir(parents=True)
  for name, path in zip(views.names, views.frame_paths):
    im = Image.fromarray(stereo_views.read_frame(path, views.remap))
    s = cfg.texture_short / min(im.size)
    if s < 1:
      im = im.resize((round(im.width * s), round(im.height * s)),
                     Image.Resampling.LANCZOS)
    im.save(atomic.inside(tmp / "textures", name,
                          scene_dir / "labels" / "train.csv", ".jpg",
                          DenseError), quality=92)
  packed = pack(meshes)
  vert_start, face_start = packed["vert_start"], packed["face_start"]
  np.savez(tmp / "model.npz", names=np.asarray(views.names, str),
           view_r_wc=views.r_wc, view_p=views.p, **packed, **surface)
  # The fused cloud: every consistent pixel, coloured by its frame.
  cam = views.cam
  xyz, rgb = [], []
  for i in range(len(views.names)):
    ok = filtered[i] > 0
    v, u = np.nonzero(ok)
    ray = np.stack([(u + 0.5 - cam.cx) / cam.fx, (v + 0.5 - cam.cy) / cam.fy,
                    np.ones(len(u))], -1) * filtered[i][ok][:, None]
    xyz.append(ray @ views.r_wc[i].T + views.p[i])
    rgb.append(views.rgb[i][ok])
  xyz, rgb = np.concatenate(xyz), np.concatenate(rgb)
  if len(xyz) > cfg.max_points:
    pick = np.random.default_rng(0).choice(len(xyz), cfg.max_points,
                                           replace=False)
    xyz, rgb = xyz[pick], rgb[pick]
  if len(xyz) == 0:
    shutil.rmtree(tmp)
    raise DenseError(f"{scene_dir}: no depth survived the consistency check "
                     "(too few overlapping frames, or wrong poses?)")
  ply.write(tmp / "points.ply", xyz, rgb)
  t_end = time.perf_counter()
  n_px = raw[0].size * len(raw)
  meta = {
      "format": FORMAT, "config": dataclasses.asdict(cfg),
      "working_camera": cam.to_dict(), "mesh_stride": stride,
      "counts": {"views": len(views.names), "faces": int(face_start[-1]),
                 "vertices": int(vert_start[-1]), "points": int(len(xyz))},
      "depth_fraction": {"raw": float((raw > 0).sum() / n_px),
                         "consistent": float((filtered > 0).sum() / n_px),
                         "filled": float((filled > 0).sum() / n_px),
                         "plane_filled": float((depths > 0).sum() / n_px),
                         "meshed": float(keep.sum() / n_px)},
      "fused": fused,
      "sparse_points_used": points is not None,
      "timings_s": {"load": t_load - t0, "stereo": t_stereo - t_load,
                    "mesh": t_mesh - t_stereo, "write": t_end - t_mesh},
      "device": str(jax.devices()[0]),
  }
  # np.load takes a flipped byte in model.npz as a wrong vertex: the
  # arrays' checksums are recorded with the model and checked at load.
  meta["files_sha256"] = {f: shards.file_sha256(tmp / f)
                          for f in ("model.npz", "points.ply")}
  (tmp / "dense.json").write_text(json.dumps(atomic.with_checksum(meta),
                                             indent=2))
  final = dense_dir(scene_dir)
  if final.exists():
    shutil.rmtree(final)
  tmp.rename(final)
  return load(scene_dir)


def ensure(scene_dir, preset: str, progress=True) -> DenseModel:
  """The scene's dense model, built with the preset's settings if absent.

  Under a lock: `synthesize --shard i/n` starts n processes over one scene,
  and only the first should build (the others wait and load it).
  """
  if is_built(scene_dir):
    return load(scene_dir)
  with atomic.locked(pathlib.Path(scene_dir) / "dense.lock"):
    if is_built(scene_dir):
      return load(scene_dir)
    for stale in pathlib.Path(scene_dir).glob("dense.tmp-*"):
      if atomic.owner_gone(stale):  # a build killed earlier
        shutil.rmtree(stale, ignore_errors=True)
    return build(scene_dir, PRESETS[preset], progress)


def override(cfg: DenseConfig, settings: list[str]) -> DenseConfig:
  """cfg with KEY=VALUE settings applied (`--set plane_fill_tol=0`), each
  value parsed to its field's type by configlib.parse_value."""
  fields = {f.name for f in dataclasses.fields(DenseConfig)}
  changes = {}
  for item in settings:
    key, sep, value = item.partition("=")
    if not sep or key not in fields:
      raise DenseError(f"--set {item!r}: use KEY=VALUE with KEY one of "
                       f"{sorted(fields)}")
    try:
      changes[key] = configlib.parse_value(value, getattr(cfg, key),
                                           f"--set {item!r}")
    except configlib.ConfigError as e:
      raise DenseError(str(e)) from None
  return dataclasses.replace(cfg, **changes)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synth.dense",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--preset", default="demo", choices=sorted(PRESETS))
  parser.add_argument("--force", action="store_true",
                      help="rebuild even if dense/ is complete")
  parser.add_argument("--set", action="append", default=[], metavar="K=V",
                      help="override a DenseConfig field of the preset "
                           "(repeatable), e.g. --set dedupe_drawn=true")
  args = parser.parse_args(argv)
  try:
    cfg = override(PRESETS[args.preset], args.set)
    if args.force or not is_built(args.scene_dir):
      model = build(args.scene_dir, cfg)
    else:
      model = load(args.scene_dir)
  except (DenseError, labels.LabelsError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(json.dumps({k: model.meta[k] for k in
                    ("counts", "depth_fraction", "timings_s", "mesh_stride")},
                   indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
