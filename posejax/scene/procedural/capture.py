"""Captures of the procedural places: a phone video plus its true poses.

    python -m posejax.scene.procedural.capture --scene stadium --preset tiny \
        --out DIR [--path walk|orbit|orbit_rolling] [--phone]

writes DIR/video.mp4 (H.264, 30 fps: the kind of file a user brings),
DIR/poses_gt.csv (posejax.scene.labels rows, one per video frame,
`frame_{i:06d}`) and DIR/camera.json (camera.Pinhole.to_dict() plus fps
and provenance).
`render_views` renders the same true scene at any poses.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import functools
import json
import os
import pathlib
import sys
import time

import numpy as np

from posejax import camera
from posejax import render
from posejax.scene import labels
from posejax.scene.procedural import courtyard
from posejax.scene.procedural import lighting as lt
from posejax.scene.procedural import path as walkpath
from posejax.scene.procedural import phone as phonelib
from posejax.scene.procedural import stadium

_MODULES = {"stadium": stadium, "courtyard": courtyard}
SCENES = {name: m.build for name, m in _MODULES.items()}
FPS = 30
HFOV_DEG = 65.0
# Video size and length per preset; prepare samples every 10th frame (3 Hz).
PRESETS = {
    "tiny": dict(width=320, height=240, num_frames=240),     # 24 samples, 8 s
    "demo": dict(width=640, height=480, num_frames=2000),    # 200 samples, 67 s
    "paper": dict(width=960, height=720, num_frames=13500),  # 1,350 samples
}
CRF = 17  # x264 quality: keeps codec loss well under the textures' detail


def phone_camera(width: int, height: int,
                 hfov_deg: float = HFOV_DEG) -> camera.Pinhole:
  """Square pixels, principal point at the image centre."""
  f = width / 2 / np.tan(np.deg2rad(hfov_deg) / 2)
  return camera.Pinhole(width, height, f, f, width / 2, height / 2)


def _check(scene: str, preset: str | None = None, lighting: str | None = None):
  if scene not in SCENES:
    raise ValueError(f"unknown scene {scene!r}; choose from {sorted(SCENES)}")
  if preset is not None and preset not in PRESETS:
    raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
  if lighting is not None:
    lt.get(lighting)


@functools.lru_cache(maxsize=4)
def build_place(scene: str, seed: int = 0):
  """The place (geometry, textures, obstacles, loops); cached per seed."""
  _check(scene)
  return SCENES[scene](int(seed))


_SCENES: dict = {}  # (scene, seed, lighting) -> pyrender.Scene
_RENDERER: list = []  # at most one live GL context


@atexit.register
def close_renderer() -> None:
  """Frees the GL context at exit (pyrender's own finalizers would run while
  Python tears modules down and print errors)."""
  while _RENDERER:
    _RENDERER.pop().close()


def _view(scene: str, seed: int, lighting: str, cam: camera.Pinhole):
  """The pyrender scene for a lighting and a renderer for the camera size.

  One renderer is kept (a new camera size replaces it): creating a GL
  context costs far more than a frame, and on EGL closing one of several
  live contexts failed here. Scenes are kept per lighting; switching between
  them re-uploads the textures (~1 s).
  """
  key = (scene, seed, lighting)
  if key not in _SCENES:
    if len(_SCENES) >= 6:
      _SCENES.pop(next(iter(_SCENES)))
    _SCENES[key] = lt.pyrender_scene(build_place(scene, seed), lt.get(lighting))
  if not _RENDERER or _RENDERER[0].cam != cam:
    close_renderer()
    _RENDERER.append(render.Renderer(cam, znear=0.1, zfar=2000.0))
  return _SCENES[key], _RENDERER[0]


PATHS = ("walk", "orbit", "orbit_rolling")
FREE_ROLL_DEG = 60.0  # "orbit_rolling": the orbit, rolled freely by +- this


def walk_poses(scene: str, preset: str, seed: int = 0, path: str = "walk"):
  """True poses of the preset's capture: (R_WC [N, 3, 3], p [N, 3]).

  path "walk" goes round the place's loop; "orbit" circles its centrepiece
  looking down (the scene module's ORBITS); "orbit_rolling" is that orbit
  with the camera rolled freely by +- FREE_ROLL_DEG.
  """
  _check(scene, preset)
  n = PRESETS[preset]["num_frames"]
  if path == "walk":
    return walkpath.walk(_MODULES[scene].LOOPS[preset], n, FPS, seed)
  if path not in ("orbit", "orbit_rolling"):
    raise ValueError(f"unknown path {path!r}; choose from {PATHS}")
  orbits = getattr(_MODULES[scene], "ORBITS", None)
  if not orbits:
    scenes = sorted(k for k, m in _MODULES.items() if getattr(m, "ORBITS", 0))
    raise ValueError(f"{scene} has no orbit capture; scenes with one: "
                     f"{scenes}")
  return walkpath.orbit(orbits[preset], n, FPS, seed,
                        FREE_ROLL_DEG if path == "orbit_rolling" else 0.0)


def render_views(scene: str, seed: int, lighting: str, cam: camera.Pinhole,
                 r_wc, p, progress: bool = False):
  """Renders the true scene -> (rgb uint8 [N, H, W, 3], depth float32 [N, H, W]).

  Poses follow docs/conventions.md (R_WC, camera centre, OpenCV axes).
  Depth is the camera-z distance to the scene's surfaces; sky pixels get 0, like
  render.Renderer's "nothing drawn".
  """
  _check(scene, lighting=lighting)
  r_wc, p = np.asarray(r_wc, np.float64), np.asarray(p, np.float64)
  if r_wc.ndim == 2:
    r_wc, p = r_wc[None], p[None]
  sc, rend = _view(scene, int(seed), lighting, cam)
  sky_depth = 0.5 * build_place(scene, seed).dome_radius
  rgb = np.empty((len(p), cam.height, cam.width, 3), np.uint8)
  depth = np.empty((len(p), cam.height, cam.width), np.float32)
  it = range(len(p))
  if progress:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top
    it = tqdm(it, desc=f"render {scene}/{lighting}", unit="frame")
  for i in it:
    rgb[i], d = rend.render(sc, r_wc[i], p[i], flat=True)
    depth[i] = np.where(d > sky_depth, 0.0, d)
  return rgb, depth


def frame_name(i: int) -> str:
  return f"frame_{i:06d}"


def _encode(frames_iter, path: pathlib.Path, width: int, height: int, fps: int):
  import av  # pylint: disable=g-import-not-at-top
  with av.open(str(path), "w", format="mp4") as container:
    stream = container.add_stream("libx264", rate=fps)
    stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
    # veryfast: half the encode time of "fast" for 0.6 dB less PSNR (34.2
    # vs 34.8 dB on 150 demo frames, measured).
    stream.options = {"crf": str(CRF), "preset": "veryfast"}
    # Fixed thread count: the same seed gives the same bytes on any machine.
    stream.thread_count = 2
    n = 0
    for rgb in frames_iter:
      frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
      for packet in stream.encode(frame):
        container.mux(packet)
      n += 1
    for packet in stream.encode():
      container.mux(packet)
  return n


def make_capture(scene: str, preset: str, out_dir, seed: int = 0,
                 lighting: str = "noon", progress: bool = True,
                 num_frames: int | None = None, path: str = "walk",
                 phone: bool = False) -> dict:
  """Renders the preset's walk through `scene` and writes the capture.

  phone=True records it as a phone does: motion blur, sensor noise and
  drifting exposure (posejax.scene.procedural.phone).

  Returns {"video", "poses", "camera"} paths, "num_frames", "fps", "width",
  "height", "seconds" (wall time). Files are written under temporary names
  and renamed at the end, so an interrupted run leaves no complete-looking
  capture. num_frames overrides the preset's length (tests).
  """
  _check(scene, preset, lighting)
  out = pathlib.Path(out_dir)
  out.mkdir(parents=True, exist_ok=True)
  t0 = time.perf_counter()
  spec = dict(PRESETS[preset])
  cam = phone_camera(spec["width"], spec["height"])
  r_wc, p = walk_poses(scene, preset, seed, path)
  if num_frames is not None:
    r_wc, p = r_wc[:num_frames], p[:num_frames]
  n = len(p)
  names = [frame_name(i) for i in range(n)]
  place = build_place(scene, seed)
  t_build = time.perf_counter() - t0
  final = {"video": out / "video.mp4", "poses": out / "poses_gt.csv",
           "camera": out / "camera.json"}
  tmp = {k: v.with_name(v.stem + ".tmp" + v.suffix) for k, v in final.items()}

  def frames():
    it = range(n)
    if progress:
      from tqdm import tqdm  # pylint: disable=g-import-not-at-top
      it = tqdm(it, desc=f"capture {scene}/{preset}/{path}/{lighting}",
                unit="frame")
    rng = np.random.default_rng([seed, 90210])
    phase = rng.uniform(0, 2 * np.pi)
    for i in it:
      if phone:
        yield phonelib.frame(
            lambda r, c: render_views(scene, seed, lighting, cam, r, c)[0][0],
            r_wc, p, i, FPS, phonelib.Phone(), rng, phase)
      else:
        yield render_views(scene, seed, lighting, cam, r_wc[i], p[i])[0][0]

  try:
    written = _encode(frames(), tmp["video"], cam.width, cam.height, FPS)
    if written != n:
      raise RuntimeError(f"{tmp['video']}: encoded {written} of {n} frames")
    labels.write_poses(tmp["poses"], names, r_wc, p)
    meta = cam.to_dict()
    meta.update(fps=FPS, num_frames=n, scene=scene, preset=preset, path=path,
                seed=int(seed), phone=(dataclasses.asdict(phonelib.Phone())
                                       if phone else None),
                lighting=lighting, hfov_deg=HFOV_DEG,
                note="true poses of every video frame are in poses_gt.csv")
    with open(tmp["camera"], "w") as f:
      json.dump(meta, f, indent=1)
    # The poses' checksum sidecar (labels.write) goes with them.
    os.replace(labels.sums_path(tmp["poses"]), labels.sums_path(final["poses"]))
    for k in ("poses", "camera", "video"):
      os.replace(tmp[k], final[k])
  finally:
    for v in [*tmp.values(), labels.sums_path(tmp["poses"])]:
      if v.exists():
        v.unlink()
  return {"video": str(final["video"]), "poses": str(final["poses"]),
          "camera": str(final["camera"]), "num_frames": n, "fps": FPS,
          "width": cam.width, "height": cam.height,
          "faces": place.face_count, "texture_mb": place.texture_bytes / 2**20,
          "seconds": time.perf_counter() - t0, "build_seconds": t_build}


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(
      prog="python -m posejax.scene.procedural.capture",
      description=__doc__.split("\n\n")[0])
  ap.add_argument("--scene", required=True, choices=sorted(SCENES))
  ap.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
  ap.add_argument("--lighting", default="noon", choices=sorted(lt.LIGHTINGS))
  ap.add_argument("--path", default="walk", choices=PATHS)
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--phone", action="store_true",
                  help="motion blur, sensor noise and drifting exposure")
  ap.add_argument("--out", required=True)
  args = ap.parse_args(argv)
  try:
    info = make_capture(args.scene, args.preset, args.out, args.seed,
                        args.lighting, path=args.path, phone=args.phone)
  except (OSError, ValueError, RuntimeError) as e:
    print(f"error: {args.out}: {e}", file=sys.stderr)
    return 1
  print(json.dumps(info, indent=1))
  return 0


if __name__ == "__main__":
  sys.exit(main())
