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
3. a mesh per frame from its filtered depth grid, textured with the frame
   itself, with pixels already explained by earlier frames dropped so the
   union stays near the face budget; plus a fused coloured point cloud.

Texturing with the frames keeps photographic detail while the geometry stays
coarse enough to rasterize at >= 40 images/s on a 2-core llvmpipe (with
`pyrender_scene`'s spatial clusters and `cull`, which hides the clusters
outside the view). The heavy
steps (sweep, consistency) are jitted JAX, so they run unchanged on a GPU.

`python -m posejax.dense --scene_dir D [--preset demo]` writes
`<scene_dir>/dense/` (model.npz, textures/, points.ply, dense.json last).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import pathlib
import shutil
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from posejax import geometry, labels, sfm
from posejax.render import Pinhole

FORMAT = "posejax-dense/1"


@dataclasses.dataclass(frozen=True)
class DenseConfig:
  long_side: int = 160        # depth-map resolution (long side, pixels)
  num_depths: int = 64        # fronto-parallel planes (inverse depth)
  ground_planes: int = 32     # ground-parallel planes (inverse height)
  num_sources: int = 4        # neighbours per reference frame
  window: int = 5             # NCC window (pixels, odd)
  min_ncc: float = 0.5        # best-half mean NCC a depth must reach
  min_std: float = 0.01       # ref-window std (0..1 grey): textureless below
  check_views: int = 6        # neighbours used for the consistency check
  min_consistent: int = 1     # of which this many must agree
  reproj_px: float = 2.0      # consistency: reprojection error (pixels)
  rel_depth: float = 0.02     # consistency: relative depth difference
  jump_base: float = 0.1      # mesh: relative depth jump allowed, plus
  jump_per_stride: float = 0.05  # this much per grid stride
  fill_px: int = 4            # fill holes up to this radius before meshing
  max_faces: int = 120_000    # mesh budget (the stride grows to fit)
  texture_short: int = 512    # texture short side (pixels)
  max_points: int = 400_000   # fused cloud cap


PRESETS = {
    "tiny": DenseConfig(long_side=64, num_depths=24, ground_planes=12,
                        num_sources=3,
                        check_views=4, max_faces=20_000, texture_short=128,
                        fill_px=3, max_points=50_000),
    "demo": DenseConfig(),
    "paper": DenseConfig(long_side=320, num_depths=128, ground_planes=64,
                         num_sources=6,
                         check_views=8, min_consistent=2, max_faces=300_000,
                         texture_short=768, fill_px=6),
}


class DenseError(ValueError):
  """A scene directory the dense model cannot be built from or read."""


# ---------------------------------------------------------------- views --


@dataclasses.dataclass
class Views:
  """The train frames at the depth-map resolution, with their poses."""
  names: list[str]
  cam: Pinhole          # working camera (depth-map size)
  grey: np.ndarray      # [N, H, W] float32 in [0, 1]
  rgb: np.ndarray       # [N, H, W, 3] uint8 (point colours)
  r_wc: np.ndarray      # [N, 3, 3]
  p: np.ndarray         # [N, 3]
  frame_paths: list[pathlib.Path]


def scene_pinhole(scene_dir: pathlib.Path) -> Pinhole:
  path = scene_dir / "scene.json"
  if not path.exists():
    raise DenseError(f"{path}: missing (run posejax.prepare first)")
  try:
    scene = json.loads(path.read_text())
    return Pinhole.from_dict(scene["pinhole"])
  except (json.JSONDecodeError, KeyError, TypeError) as e:
    raise DenseError(f"{path}: no usable 'pinhole' entry ({e})") from None


def _distort(model: str, params, x, y):
  """COLMAP camera models: normalized pinhole coords -> distorted ones."""
  if model in ("PINHOLE", "SIMPLE_PINHOLE"):
    return x, y
  r2 = x * x + y * y
  if model == "SIMPLE_RADIAL":
    radial = params[3] * r2
    return x * (1 + radial), y * (1 + radial)
  if model == "RADIAL":
    radial = params[3] * r2 + params[4] * r2 * r2
    return x * (1 + radial), y * (1 + radial)
  if model == "OPENCV":
    k1, k2, p1, p2 = params[4:8]
    radial = k1 * r2 + k2 * r2 * r2
    return (x * (1 + radial) + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * (1 + radial) + 2 * p2 * x * y + p1 * (r2 + 2 * y * y))
  raise DenseError(f"camera model {model!r} is not supported for "
                   "undistortion (PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, "
                   "RADIAL, OPENCV are)")


def undistort_map(camera: dict, pinhole: Pinhole) -> np.ndarray | None:
  """Source pixel (x, y) [H, W, 2] in the stored frame per pinhole pixel.

  scene.json's frames/ keep the camera's distortion while `pinhole` is the
  undistorted camera that labels, shards and renders use; the textures and
  stereo must be on that pinhole too. None when nothing needs resampling.
  """
  model, params = camera.get("model", "PINHOLE"), list(camera.get("params",
                                                                  []))
  same = (int(camera.get("width", pinhole.width)) == pinhole.width and
          int(camera.get("height", pinhole.height)) == pinhole.height)
  if model in ("PINHOLE", "SIMPLE_PINHOLE") and same:
    return None
  if model == "SIMPLE_PINHOLE" or model in ("SIMPLE_RADIAL", "RADIAL"):
    fx = fy = params[0]
    cx, cy = params[1], params[2]
  else:
    fx, fy, cx, cy = params[:4]
  v, u = np.mgrid[0:pinhole.height, 0:pinhole.width] + 0.5
  x = (u - pinhole.cx) / pinhole.fx
  y = (v - pinhole.cy) / pinhole.fy
  xd, yd = _distort(model, params, x, y)
  return np.stack([xd * fx + cx, yd * fy + cy], -1).astype(np.float32)


def read_frame(path: pathlib.Path, remap: np.ndarray | None) -> np.ndarray:
  """A stored frame resampled onto the scene's pinhole camera (bilinear)."""
  return sfm.undistort(np.asarray(Image.open(path).convert("RGB")), remap)


def frame_remap(scene_dir) -> np.ndarray | None:
  scene = json.loads((pathlib.Path(scene_dir) / "scene.json").read_text())
  camera = scene.get("camera")
  if not camera:
    return None
  return undistort_map(camera, Pinhole.from_dict(scene["pinhole"]))


def load_views(scene_dir, long_side: int) -> Views:
  scene_dir = pathlib.Path(scene_dir)
  cam = scene_pinhole(scene_dir)
  remap = frame_remap(scene_dir)
  names, rows = labels.read(scene_dir / "labels" / "train.csv")
  if len(names) < 2:
    raise DenseError(f"{scene_dir}/labels/train.csv: {len(names)} frames; "
                     "dense stereo needs at least 2")
  r_wc, p = geometry.pose_from_label(rows)
  work = cam.scaled(long_side / max(cam.width, cam.height))
  grey, rgb, paths = [], [], []
  for name in names:
    path = scene_dir / "frames" / f"{name}.jpg"
    if not path.exists():
      raise DenseError(f"{path}: frame listed in labels/train.csv is missing")
    arr = read_frame(path, remap)
    if arr.shape[:2] != (cam.height, cam.width):
      raise DenseError(f"{path}: {arr.shape[1]}x{arr.shape[0]}, but "
                       f"scene.json's pinhole is {cam.width}x{cam.height} "
                       "and its camera entry does not map one to the other")
    small = np.asarray(Image.fromarray(arr).resize((work.width, work.height),
                                                   Image.Resampling.BOX))
    rgb.append(small)
    grey.append(small.astype(np.float32) @ [0.299, 0.587, 0.114] / 255.0)
    paths.append(path)
  return Views(names, work, np.stack(grey).astype(np.float32), np.stack(rgb),
               r_wc, p, paths)


def relative(r_wc, p, i, j):
  """(R, t) with X_j = R X_i + t for camera coordinates of views i and j."""
  rot = r_wc[j].T @ r_wc[i]
  return rot, r_wc[j].T @ (p[i] - p[j])


def depth_ranges(views: Views, points: np.ndarray | None) -> np.ndarray:
  """[N, 2] (near, far) per view.

  From the sparse cloud's depths in the view when there is one; otherwise
  around the point the optical axes converge on (fine for a capture that
  circles or faces its subject; a walk-through has a sparse cloud).
  """
  n = len(views.names)
  out = np.zeros((n, 2))
  fwd = views.r_wc[:, :, 2]
  if points is None or len(points) < 50:
    # Least-squares point closest to every optical axis.
    proj = np.eye(3)[None] - fwd[:, :, None] * fwd[:, None, :]
    centre = np.linalg.lstsq(proj.sum(0), np.einsum("nij,nj->i", proj,
                                                    views.p), rcond=None)[0]
    d = np.einsum("ni,ni->n", centre - views.p, fwd)
    base = np.linalg.norm(views.p[:, None] - views.p[None], axis=-1)
    np.fill_diagonal(base, np.inf)
    b = max(float(np.median(base.min(1))), 1e-6)
    out[:, 0], out[:, 1] = d * 0.25, d * 4.0
    # Axes that meet behind the cameras (an outward-looking walk): only the
    # baseline gives a scale.
    diverge = d < 2 * b
    out[diverge] = 1.5 * b, 100.0 * b
    return out
  cam = views.cam
  for i in range(n):
    x_c = (points - views.p[i]) @ views.r_wc[i]
    z = x_c[:, 2]
    front = z > 1e-6
    u = x_c[front, 0] / z[front] * cam.fx + cam.cx
    v = x_c[front, 1] / z[front] * cam.fy + cam.cy
    inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    zs = z[front][inside]
    if len(zs) < 20:
      zs = np.abs(z)
    lo, hi = np.percentile(zs, [1, 99])
    out[i] = lo * 0.7, hi * 1.5
  return out


def select_sources(views: Views, ranges: np.ndarray, k: int) -> np.ndarray:
  """[N, k] neighbour indices: facing the same way, with a useful baseline.

  The score peaks at a ~8 degree triangulation angle at the view's median
  depth: smaller baselines give noisy depth, larger ones little overlap.
  """
  fwd = views.r_wc[:, :, 2]
  cos = np.clip(fwd @ fwd.T, -1, 1)
  base = np.linalg.norm(views.p[:, None] - views.p[None], axis=-1)
  depth = np.sqrt(ranges[:, 0] * ranges[:, 1])[:, None]
  tri = np.degrees(np.arctan2(base, depth))
  score = np.exp(-0.5 * ((tri - 8.0) / 6.0) ** 2) * (cos > np.cos(np.radians(50)))
  score = score + 1e-6 * cos  # ties (e.g. no good pair): most parallel wins
  np.fill_diagonal(score, -np.inf)
  k = min(k, len(views.names) - 1)
  return np.argsort(-score, axis=1)[:, :k]


# ---------------------------------------------------------------- stereo --


def _rays(cam: Pinhole) -> jnp.ndarray:
  v, u = jnp.mgrid[0:cam.height, 0:cam.width].astype(jnp.float32) + 0.5
  return jnp.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                    jnp.ones_like(u)], -1)


def _window_count(shape, window) -> np.ndarray:
  # Pixels inside the image per window; numpy, so XLA needn't fold it.
  pad = window // 2
  rows = [np.convolve(np.ones(n), np.ones(window))[pad:pad + n]
          for n in shape]
  return np.outer(*rows).astype(np.float32)


def _box_mean(x, window):
  pad = window // 2
  total = jax.lax.reduce_window(x, 0.0, jax.lax.add,
                                (1,) * (x.ndim - 2) + (window, window),
                                (1,) * x.ndim,
                                [(0, 0)] * (x.ndim - 2) + [(pad, pad)] * 2)
  return total / _window_count(x.shape[-2:], window)


def _project(cam, x):
  z = x[..., 2]
  zs = jnp.where(z > 1e-6, z, 1e-6)
  return x[..., 0] / zs * cam.fx + cam.cx, x[..., 1] / zs * cam.fy + cam.cy, z


def _sample(img, u, v, order):
  # map_coordinates indexes array cells; pixel centres sit at index + 0.5.
  return jax.scipy.ndimage.map_coordinates(img, [v - 0.5, u - 0.5],
                                           order=order, mode="nearest")


@functools.partial(jax.jit, static_argnames=("cam", "window", "keep"))
def sweep(ref, srcs, rot, trans, normals, params, family, *, cam, window,
          keep):
  """Plane sweep: ([H, W] depth, [H, W] best-half NCC, [H, W] ref std).

  ref [H, W], srcs [S, H, W] grey; rot [S, 3, 3], trans [S, 3] map ref
  camera coordinates to each source's. Hypothesis k is the plane
  {X : normals[k] . X = 1 / params[k]} in ref camera coordinates, so a
  pixel's depth is 1 / (params[k] * normals[k] . ray). Planes come in
  families (family[k]), each ascending in params: fronto-parallel planes
  (params = inverse depth) and ground-parallel ones (inverse camera
  height), which is what lets a slanted floor seen at a grazing angle match
  through a fronto-parallel window (Gallup et al. 2007).
  """
  rays = _rays(cam)
  mu_r = _box_mean(ref, window)
  var_r = jnp.maximum(_box_mean(ref * ref, window) - mu_r ** 2, 0.0)

  def depth_of(n, q):
    dot = rays @ n
    return jnp.where(dot > 1e-3, 1.0 / (q * jnp.maximum(dot, 1e-3)), -1.0)

  def cost(hyp):
    n, q = hyp
    depth = depth_of(n, q)
    x = jnp.einsum("sij,hwj->shwi", rot, rays * jnp.abs(depth)[..., None]
                   ) + trans[:, None, None]
    u, v, z = _project(cam, x)
    inside = (z > 1e-6) & (u >= 0) & (u < cam.width) & (v >= 0) & (
        v < cam.height) & (depth > 0)
    warped = jax.vmap(lambda s, uu, vv: _sample(s, uu, vv, 1))(srcs, u, v)
    mu_w = _box_mean(warped, window)
    var_w = jnp.maximum(_box_mean(warped * warped, window) - mu_w ** 2, 0.0)
    cov = _box_mean(warped * ref, window) - mu_w * mu_r
    ncc = cov / jnp.sqrt(var_r * var_w + 1e-8)
    # A source that does not see the pixel abstains instead of voting -1:
    # in a walk-through most pixels are seen by only some neighbours.
    ncc = jnp.where(inside, ncc, -3.0)
    best = jnp.sort(ncc, axis=0)[-keep:]
    seen = best > -2.0
    count = seen.sum(0)
    mean = jnp.where(seen, best, 0.0).sum(0) / jnp.maximum(count, 1)
    return 1.0 - jnp.where(count > 0, mean, -1.0)

  costs = jax.lax.map(cost, (normals, params), batch_size=4)  # [D, H, W]
  d = len(params)
  idx = jnp.argmin(costs, axis=0)
  lo, hi = jnp.clip(idx - 1, 0, d - 1), jnp.clip(idx + 1, 0, d - 1)
  pick = lambda i: jnp.take_along_axis(costs, i[None], 0)[0]
  c0, c1, c2 = pick(lo), pick(idx), pick(hi)
  fam = family[idx]
  inner = (lo != idx) & (hi != idx) & (family[lo] == fam) & (
      family[hi] == fam)
  denom = c0 - 2 * c1 + c2
  offset = jnp.where((denom > 1e-9) & inner,
                     jnp.clip(0.5 * (c0 - c2) / jnp.where(denom > 1e-9,
                                                           denom, 1.0),
                              -0.5, 0.5), 0.0)
  # Interpolate the parameter towards the neighbour on the offset's side.
  other = jnp.where(offset < 0, lo, hi)
  q = params[idx] + jnp.abs(offset) * (params[other] - params[idx])
  n = normals[idx]  # [H, W, 3]
  dot = jnp.sum(rays * n, -1)
  depth = jnp.where(dot > 1e-3, 1.0 / (q * jnp.maximum(dot, 1e-3)), 0.0)
  return depth, 1.0 - c1, jnp.sqrt(var_r)


def hypotheses(views: Views, i: int, near: float, far: float,
               heights: tuple[float, float], cfg: "DenseConfig"):
  """(normals [D, 3], params [D], family [D]) for view i's sweep."""
  fronto_q = np.linspace(1.0 / far, 1.0 / near, cfg.num_depths)
  down = -(views.r_wc[i].T @ np.array([0.0, 0.0, 1.0]))  # ground normal
  ground_q = np.linspace(1.0 / heights[1], 1.0 / heights[0],
                         cfg.ground_planes)
  normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (cfg.num_depths, 1)),
                            np.tile(down, (cfg.ground_planes, 1))])
  params = np.concatenate([fronto_q, ground_q])
  family = np.repeat([0, 1], [cfg.num_depths, cfg.ground_planes])
  return (jnp.asarray(normals, jnp.float32), jnp.asarray(params, jnp.float32),
          jnp.asarray(family, jnp.int32))


def height_range(views: Views, points, ranges) -> tuple[float, float]:
  """Camera heights above the ground to sweep: from the cloud's points
  below the cameras, else from the depth range."""
  if points is not None and len(points) >= 50:
    below = (np.median(views.p[:, 2]) - points[:, 2])
    below = below[below > 0]
    if len(below) >= 20:
      lo, hi = np.percentile(below, [2, 98])
      return float(max(lo * 0.5, 1e-3)), float(hi * 1.5)
  return float(np.min(ranges[:, 0]) * 0.2), float(np.max(ranges[:, 1]))


@functools.partial(jax.jit, static_argnames=("cam",))
def consistent_count(depth_i, depths_j, rot_ij, trans_ij, *, cam,
                     reproj_px, rel_depth):
  """How many views j confirm view i's depth, per pixel ([H, W] int32).

  A pixel of i is back-projected, projected into j, j's depth there is
  back-projected and projected back into i: it must land within reproj_px
  of where it started, at a depth within rel_depth of i's projected one.
  depth 0 means no depth.
  """
  rays = _rays(cam)
  u0, v0 = rays[..., 0] * cam.fx + cam.cx, rays[..., 1] * cam.fy + cam.cy
  x_i = rays * depth_i[..., None]

  def one(depth_j, rot, trans):
    x_j = x_i @ rot.T + trans
    u, v, z = _project(cam, x_j)
    inside = (z > 1e-6) & (u >= 0) & (u < cam.width) & (v >= 0) & (
        v < cam.height)
    ui, vi = jnp.floor(u) + 0.5, jnp.floor(v) + 0.5
    d_j = _sample(depth_j, ui, vi, 0)
    back = jnp.stack([(ui - cam.cx) / cam.fx, (vi - cam.cy) / cam.fy,
                      jnp.ones_like(ui)], -1) * d_j[..., None]
    x_back = (back - trans) @ rot  # R^T (X - t): back into i's frame
    ub, vb, _ = _project(cam, x_back)
    err = jnp.hypot(ub - u0, vb - v0)
    ok = (inside & (d_j > 0) & (depth_i > 0) & (err < reproj_px)
          & (jnp.abs(z - d_j) < rel_depth * d_j))
    return ok.astype(jnp.int32)

  return jax.vmap(one)(depths_j, rot_ij, trans_ij).sum(0)


def median3(depth: np.ndarray) -> np.ndarray:
  """3x3 median of the valid depths around each valid pixel.

  WTA depth has isolated plane-sized steps; the median removes them without
  blurring occlusion edges, so textures from neighbouring frames meet.
  """
  pad = np.pad(np.where(depth > 0, depth, np.nan), 1, constant_values=np.nan)
  win = np.lib.stride_tricks.sliding_window_view(pad, (3, 3)).reshape(
      depth.shape + (9,))
  with np.errstate(all="ignore"):
    import warnings  # pylint: disable=g-import-not-at-top
    with warnings.catch_warnings():
      warnings.simplefilter("ignore", RuntimeWarning)
      med = np.nanmedian(win, axis=-1)
  return np.where(depth > 0, med, 0.0).astype(np.float32)


def fill_holes(depth: np.ndarray, radius: int) -> np.ndarray:
  """Fills holes up to `radius` pixels from valid depth (inverse-depth mean).

  Gaps the NCC rejected inside a surface (specular spots, repeated texture)
  otherwise become holes in the mesh; larger gaps stay empty (sky).
  """
  inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-9), 0.0)
  valid = (depth > 0).astype(np.float64)
  out = depth.copy()
  for _ in range(radius):
    pad_i, pad_v = np.pad(inv, 1), np.pad(valid, 1)
    s = sum(pad_i[1 + dy:pad_i.shape[0] - 1 + dy, 1 + dx:pad_i.shape[1] - 1 + dx]
            for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    c = sum(pad_v[1 + dy:pad_v.shape[0] - 1 + dy, 1 + dx:pad_v.shape[1] - 1 + dx]
            for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    grow = (valid == 0) & (c >= 3)  # only into concave gaps, not off edges
    inv = np.where(grow, s / np.maximum(c, 1), inv)
    valid = np.where(grow, 1.0, valid)
  out = np.where(valid > 0, 1.0 / np.maximum(inv, 1e-12), 0.0)
  return out.astype(np.float32)


def stereo_depths(views: Views, cfg: DenseConfig, points=None, progress=True):
  """Raw, then consistency-filtered depth maps: ([N, H, W], [N, H, W])."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  ranges = depth_ranges(views, points)
  sources = select_sources(views, ranges, max(cfg.num_sources, cfg.check_views))
  n = len(views.names)
  raw = np.zeros_like(views.grey)
  keep = max(1, (min(cfg.num_sources, n - 1) + 1) // 2)
  heights = height_range(views, points, ranges)
  for i in tqdm(range(n), desc="plane sweep", disable=not progress):
    src = sources[i, :cfg.num_sources]
    rt = [relative(views.r_wc, views.p, i, j) for j in src]
    near, far = ranges[i]
    depth, ncc, std = sweep(
        jnp.asarray(views.grey[i]), jnp.asarray(views.grey[src]),
        jnp.asarray(np.stack([r for r, _ in rt]), jnp.float32),
        jnp.asarray(np.stack([t for _, t in rt]), jnp.float32),
        *hypotheses(views, i, near, far, heights, cfg), cam=views.cam,
        window=cfg.window, keep=keep)
    good = (np.asarray(ncc) >= cfg.min_ncc) & (np.asarray(std) >= cfg.min_std)
    raw[i] = np.where(good, np.asarray(depth), 0.0)
  filtered = np.zeros_like(raw)
  need = min(cfg.min_consistent, sources.shape[1])
  for i in tqdm(range(n), desc="consistency", disable=not progress):
    nb = sources[i, :cfg.check_views]
    rt = [relative(views.r_wc, views.p, i, j) for j in nb]
    count = consistent_count(
        jnp.asarray(raw[i]), jnp.asarray(raw[nb]),
        jnp.asarray(np.stack([r for r, _ in rt]), jnp.float32),
        jnp.asarray(np.stack([t for _, t in rt]), jnp.float32),
        cam=views.cam, reproj_px=cfg.reproj_px, rel_depth=cfg.rel_depth)
    filtered[i] = np.where(np.asarray(count) >= need, raw[i], 0.0)
  return raw, filtered


# ------------------------------------------------------------------ mesh --


def drop_redundant(views: Views, depths: np.ndarray, cfg: DenseConfig,
                   progress=True) -> np.ndarray:
  """[N, H, W] bool: the pixels each view's mesh keeps.

  Views are visited richest first; a pixel whose surface an already kept
  view explains (same consistency test, one confirming view) is dropped, then
  the kept set is grown by one pixel so neighbouring patches overlap instead
  of leaving cracks.
  """
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  n = len(views.names)
  order = np.argsort(-(depths > 0).reshape(n, -1).sum(1))
  keep = np.zeros(depths.shape, bool)
  kept_depth = np.zeros_like(depths)
  m = min(cfg.check_views, n)
  done = []
  for i in tqdm(order, desc="dedupe", disable=not progress):
    valid = depths[i] > 0
    if done:
      d = np.linalg.norm(views.p[done] - views.p[i], axis=1)
      cos = views.r_wc[done][:, :, 2] @ views.r_wc[i][:, 2]
      near = [done[k] for k in np.argsort(d - 1e3 * (cos > 0))[:m]]
      rt = [relative(views.r_wc, views.p, i, j) for j in near]
      pad = m - len(near)
      rots = np.stack([r for r, _ in rt] + [np.eye(3)] * pad)
      trans = np.stack([t for _, t in rt] + [np.zeros(3)] * pad)
      dj = np.concatenate([kept_depth[near],
                           np.zeros((pad,) + depths.shape[1:], np.float32)])
      seen = np.asarray(consistent_count(
          jnp.asarray(depths[i]), jnp.asarray(dj),
          jnp.asarray(rots, jnp.float32), jnp.asarray(trans, jnp.float32),
          cam=views.cam, reproj_px=2.0 * cfg.reproj_px,
          rel_depth=3.0 * cfg.rel_depth)) > 0
      # Opening first: a scatter of single "new" pixels is stereo noise on a
      # surface already owned, and would texture it in confetti.
      own = _grow(~_grow(~(valid & ~seen), 1), 1 + 2)
      keep[i] = own & valid
    else:
      keep[i] = valid
    kept_depth[i] = np.where(keep[i], depths[i], 0.0)
    done.append(int(i))
  return keep


def _grow(mask: np.ndarray, steps: int) -> np.ndarray:
  """Binary dilation by `steps` pixels (4-neighbourhood)."""
  out = mask.copy()
  for _ in range(steps):
    m = out.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
  return out


def grid_mesh(depth, keep, cam: Pinhole, r_wc, p, stride: int,
              max_jump: float):
  """A view's depth grid as triangles: (vertices [V, 3], uv [V, 2], faces).

  One vertex per stride-th pixel centre; a quad's two triangles are dropped
  where the depth jumps by more than max_jump (relative): that is an
  occlusion edge, not a surface. Winding is counter-clockwise on screen, so
  back faces (the far side of a surface) are culled.
  """
  ys = np.arange(0, cam.height, stride)
  xs = np.arange(0, cam.width, stride)
  d = depth[np.ix_(ys, xs)]
  ok = keep[np.ix_(ys, xs)] & (d > 0)
  u, v = np.meshgrid(xs + 0.5, ys + 0.5)
  idx = np.full(d.shape, -1, np.int64)
  idx[ok] = np.arange(ok.sum())
  x_c = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                  np.ones_like(u)], -1)[ok] * d[ok][:, None]
  verts = x_c @ r_wc.T + p
  uv = np.stack([u[ok] / cam.width, 1.0 - v[ok] / cam.height], -1)
  a, b = idx[:-1, :-1], idx[:-1, 1:]
  c, e = idx[1:, :-1], idx[1:, 1:]
  da, db, dc, de = d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:]
  faces = []
  for (i0, i1, i2), (d0, d1, d2) in (((a, c, b), (da, dc, db)),
                                     ((b, c, e), (db, dc, de))):
    good = (i0 >= 0) & (i1 >= 0) & (i2 >= 0)
    dmax = np.maximum(np.maximum(d0, d1), d2)
    dmin = np.minimum(np.minimum(d0, d1), d2)
    good &= dmax < dmin * (1.0 + max_jump)
    faces.append(np.stack([i0[good], i1[good], i2[good]], -1))
  return (verts.astype(np.float32), uv.astype(np.float32),
          np.concatenate(faces).astype(np.int32))


def _count_faces(keep, stride):
  k = keep[:, ::stride, ::stride]
  quads = k[:, :-1, :-1] & k[:, 1:, :-1] & k[:, :-1, 1:] & k[:, 1:, 1:]
  return 2 * int(quads.sum())


def mesh_views(views: Views, depths, keep, cfg: DenseConfig):
  """Per-view meshes under the face budget: list of (verts, uv, faces)."""
  stride = 1
  while _count_faces(keep, stride) > cfg.max_faces and stride < 16:
    stride += 1
  # Slanted ground seen at a grazing angle needs slack (stadium coverage
  # 0.84 -> 0.91); too much lets triangles bridge occlusion edges (fox:
  # 2.4 dB lower PSNR). docs/synthesis.md has both measurements.
  max_jump = cfg.jump_base + cfg.jump_per_stride * stride
  meshes = [grid_mesh(depths[i], keep[i], views.cam, views.r_wc[i],
                      views.p[i], stride, max_jump)
            for i in range(len(views.names))]
  return meshes, stride


# ----------------------------------------------------------- model files --


def read_points(path) -> tuple[np.ndarray, np.ndarray]:
  """A PLY point cloud (or mesh vertices) -> (xyz [N, 3], rgb uint8 [N, 3])."""
  import trimesh  # pylint: disable=g-import-not-at-top
  path = pathlib.Path(path)
  if not path.exists():
    raise DenseError(f"{path} does not exist")
  try:
    geom = trimesh.load(path, process=False)
  except Exception as e:  # trimesh raises many types on a bad file
    raise DenseError(f"{path}: not a readable PLY ({e})") from None
  xyz = np.asarray(geom.vertices, np.float64)
  colors = getattr(geom, "colors", None)
  if colors is None or len(colors) != len(xyz):
    colors = getattr(getattr(geom, "visual", None), "vertex_colors", None)
  if colors is None or len(colors) != len(xyz):
    colors = np.full((len(xyz), 4), 200, np.uint8)
  return xyz, np.asarray(colors)[:, :3].astype(np.uint8)


def write_points(path, xyz, rgb) -> None:
  import trimesh  # pylint: disable=g-import-not-at-top
  path = pathlib.Path(path)
  tmp = path.with_name(path.name + ".tmp.ply")
  cloud = trimesh.PointCloud(np.asarray(xyz, np.float64),
                             colors=np.concatenate(
                                 [rgb, np.full((len(rgb), 1), 255, np.uint8)],
                                 1))
  cloud.export(tmp)
  tmp.replace(path)


@dataclasses.dataclass
class DenseModel:
  """The fused model: textured per-view meshes and a coloured cloud."""
  root: pathlib.Path
  names: list[str]
  vertices: np.ndarray   # [V, 3] float32, world frame
  uv: np.ndarray         # [V, 2]
  faces: np.ndarray      # [F, 3] int32, indices into the view's own vertices
  vert_start: np.ndarray  # [N + 1]
  face_start: np.ndarray  # [N + 1]
  points: np.ndarray     # [P, 3] fused cloud
  colors: np.ndarray     # [P, 3] uint8
  meta: dict

  @property
  def num_faces(self) -> int:
    return int(self.face_start[-1])

  def texture(self, i: int) -> np.ndarray:
    return np.asarray(Image.open(self.root / "textures" /
                                 f"{self.names[i]}.jpg").convert("RGB"))

  def atlas(self, max_side: int = 4096):
    """Textures packed into pages: ([page images], per-view (page, u0, v0,
    du, dv) in GL texture coordinates).

    One primitive per page instead of one per frame: pyrender's per-draw
    Python overhead (~1 ms a primitive) otherwise outweighs rasterizing.
    """
    th, tw = self.texture(0).shape[:2]
    cols, rows = max(1, max_side // tw), max(1, max_side // th)
    per_page = cols * rows
    n = len(self.names)
    pages, place = [], []
    for start in range(0, n, per_page):
      count = min(per_page, n - start)
      pc, pr = min(cols, count), -(-count // cols)
      page = np.zeros((pr * th, pc * tw, 3), np.uint8)
      for k in range(count):
        r, c = divmod(k, cols)
        tex = self.texture(start + k)
        if tex.shape[:2] != (th, tw):
          raise DenseError(f"{self.root}/textures: {self.names[start + k]} is "
                           f"{tex.shape[1]}x{tex.shape[0]}, not {tw}x{th}")
        page[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = tex
        # GL's v runs up from the page's last row.
        place.append((len(pages), c * tw / page.shape[1],
                      1.0 - (r + 1) * th / page.shape[0],
                      tw / page.shape[1], th / page.shape[0]))
      pages.append(page)
    return pages, place

  def pyrender_scene(self, faces_per_cluster: int = 6000):
    """A pyrender.Scene of the model, cut into spatial clusters for `cull`.

    Faces are grouped by k-means on their centroids (one pyrender Mesh per
    cluster, one primitive per atlas page it touches); `cull` hides the
    clusters outside a camera's frustum, so llvmpipe never transforms
    geometry behind the camera.
    """
    import pyrender  # pylint: disable=g-import-not-at-top
    from scipy.spatial import cKDTree  # pylint: disable=g-import-not-at-top
    pages, place = self.atlas()
    uv = np.zeros_like(self.uv)
    face_page = np.zeros(self.num_faces, np.int32)
    faces = np.zeros_like(self.faces)
    for i, (page, u0, v0, du, dv) in enumerate(place):
      f0, f1 = self.face_start[i], self.face_start[i + 1]
      v_0, v_1 = self.vert_start[i], self.vert_start[i + 1]
      uv[v_0:v_1] = self.uv[v_0:v_1] * [du, dv] + [u0, v0]
      faces[f0:f1] = self.faces[f0:f1] + v_0
      face_page[f0:f1] = page
    if not len(faces):
      raise DenseError(f"{self.root}: the dense model has no faces")
    centre = self.vertices[faces].mean(1)
    k = int(np.clip(len(faces) // faces_per_cluster, 1, 24))
    rng = np.random.default_rng(0)
    means = centre[rng.choice(len(centre), k, replace=False)]
    for _ in range(8):
      label = cKDTree(means).query(centre)[1]
      for c in range(k):
        if (label == c).any():
          means[c] = centre[label == c].mean(0)
    textures = [pyrender.Texture(source=p, source_channels="RGB")
                for p in pages]
    materials = [pyrender.MetallicRoughnessMaterial(
        baseColorTexture=t, metallicFactor=0.0, doubleSided=False)
                 for t in textures]
    scene = pyrender.Scene(ambient_light=(1.0, 1.0, 1.0))
    clusters = []
    for c in range(k):
      prims, corners = [], []
      for page in range(len(pages)):
        sel = faces[(label == c) & (face_page == page)]
        if not len(sel):
          continue
        # Only vertices a face uses: llvmpipe transforms every vertex sent.
        used, local = np.unique(sel, return_inverse=True)
        prims.append(pyrender.Primitive(
            positions=self.vertices[used], texcoord_0=uv[used],
            indices=local.reshape(-1, 3).astype(np.int32),
            material=materials[page]))
        corners.append(self.vertices[used])
      if prims:
        pts = np.concatenate(corners)
        lo, hi = pts.min(0), pts.max(0)
        box = np.array([[x, y, z] for x in (lo[0], hi[0])
                        for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        mesh = pyrender.Mesh(prims)
        scene.add(mesh)
        clusters.append((mesh, box))
    scene.posejax_clusters = clusters
    return scene


def cull(scene, cam: Pinhole, r_wc, p) -> int:
  """Hides the clusters of a DenseModel scene outside the camera's frustum.

  Returns how many stay visible. A no-op on other scenes. Conservative: a
  box is hidden only when all 8 corners are beyond one frustum plane.
  """
  clusters = getattr(scene, "posejax_clusters", None)
  if not clusters:
    return -1
  r_wc, p = np.asarray(r_wc), np.asarray(p)
  boxes = np.stack([b for _, b in clusters])  # [K, 8, 3]
  x = (boxes - p) @ r_wc  # camera coordinates
  z = x[..., 2]
  lo_u, hi_u = -cam.cx / cam.fx, (cam.width - cam.cx) / cam.fx
  lo_v, hi_v = -cam.cy / cam.fy, (cam.height - cam.cy) / cam.fy
  outside = ((z <= 0).all(1)
             | (x[..., 0] < lo_u * z).all(1) | (x[..., 0] > hi_u * z).all(1)
             | (x[..., 1] < lo_v * z).all(1) | (x[..., 1] > hi_v * z).all(1))
  for (mesh, _), out in zip(clusters, outside):
    mesh.is_visible = not out
  return int((~outside).sum())


def dense_dir(scene_dir) -> pathlib.Path:
  return pathlib.Path(scene_dir) / "dense"


def is_built(scene_dir) -> bool:
  return (dense_dir(scene_dir) / "dense.json").exists()


def load(scene_dir) -> DenseModel:
  root = dense_dir(scene_dir)
  meta_path = root / "dense.json"
  if not meta_path.exists():
    raise DenseError(f"{meta_path}: no complete dense model (run "
                     f"python -m posejax.dense --scene_dir {scene_dir})")
  meta = json.loads(meta_path.read_text())
  if meta.get("format") != FORMAT:
    raise DenseError(f"{meta_path}: format {meta.get('format')!r}, expected "
                     f"{FORMAT!r}")
  with np.load(root / "model.npz") as z:
    arrays = {k: z[k] for k in z.files}
  xyz, rgb = read_points(root / "points.ply")
  return DenseModel(root, [str(n) for n in arrays["names"]],
                    arrays["vertices"], arrays["uv"], arrays["faces"],
                    arrays["vert_start"], arrays["face_start"], xyz, rgb, meta)


def build(scene_dir, cfg: DenseConfig, progress=True) -> DenseModel:
  """Builds <scene_dir>/dense/ from the train frames; returns the model.

  Written into dense.tmp/ and renamed, so an interrupted build leaves
  nothing that looks complete.
  """
  scene_dir = pathlib.Path(scene_dir)
  t0 = time.perf_counter()
  views = load_views(scene_dir, cfg.long_side)
  points = None
  if (scene_dir / "points.ply").exists():
    points = read_points(scene_dir / "points.ply")[0]
  t_load = time.perf_counter()
  raw, filtered = stereo_depths(views, cfg, points, progress)
  t_stereo = time.perf_counter()
  depths = np.stack([fill_holes(median3(d), cfg.fill_px)
                     for d in filtered])
  keep = drop_redundant(views, depths, cfg, progress)
  meshes, stride = mesh_views(views, depths, keep, cfg)
  t_mesh = time.perf_counter()

  tmp = scene_dir / "dense.tmp"
  if tmp.exists():
    shutil.rmtree(tmp)
  (tmp / "textures").mkdir(parents=True)
  remap = frame_remap(scene_dir)
  for name, path in zip(views.names, views.frame_paths):
    im = Image.fromarray(read_frame(path, remap))
    s = cfg.texture_short / min(im.size)
    if s < 1:
      im = im.resize((round(im.width * s), round(im.height * s)),
                     Image.Resampling.LANCZOS)
    im.save(tmp / "textures" / f"{name}.jpg", quality=92)
  vert_start = np.cumsum([0] + [len(m[0]) for m in meshes])
  face_start = np.cumsum([0] + [len(m[2]) for m in meshes])
  np.savez(tmp / "model.npz",
           names=np.asarray(views.names, str),
           vertices=np.concatenate([m[0] for m in meshes]),
           uv=np.concatenate([m[1] for m in meshes]),
           faces=np.concatenate([m[2] for m in meshes]),
           vert_start=vert_start, face_start=face_start)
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
  write_points(tmp / "points.ply", xyz, rgb)
  t_end = time.perf_counter()
  n_px = raw[0].size * len(raw)
  meta = {
      "format": FORMAT, "config": dataclasses.asdict(cfg),
      "working_camera": cam.to_dict(), "mesh_stride": stride,
      "counts": {"views": len(views.names), "faces": int(face_start[-1]),
                 "vertices": int(vert_start[-1]), "points": int(len(xyz))},
      "depth_fraction": {"raw": float((raw > 0).sum() / n_px),
                         "consistent": float((filtered > 0).sum() / n_px),
                         "filled": float((depths > 0).sum() / n_px),
                         "meshed": float(keep.sum() / n_px)},
      "sparse_points_used": points is not None,
      "timings_s": {"load": t_load - t0, "stereo": t_stereo - t_load,
                    "mesh": t_mesh - t_stereo, "write": t_end - t_mesh},
      "device": str(jax.devices()[0]),
  }
  (tmp / "dense.json").write_text(json.dumps(meta, indent=2))
  final = dense_dir(scene_dir)
  if final.exists():
    shutil.rmtree(final)
  tmp.rename(final)
  return load(scene_dir)


def ensure(scene_dir, preset: str, progress=True) -> DenseModel:
  """The scene's dense model, built with the preset's settings if absent."""
  if is_built(scene_dir):
    return load(scene_dir)
  return build(scene_dir, PRESETS[preset], progress)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.dense",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--preset", default="demo", choices=sorted(PRESETS))
  parser.add_argument("--force", action="store_true",
                      help="rebuild even if dense/ is complete")
  args = parser.parse_args(argv)
  try:
    if args.force or not is_built(args.scene_dir):
      model = build(args.scene_dir, PRESETS[args.preset])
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
