"""Plane-sweep stereo for synth.dense: a filtered depth map per train frame.

On the train frames at the depth-map resolution with their poses
(posejax.synth.stereo_views.Views): each frame's depth range and
best-overlapping neighbours, the jitted sweep (zero-mean NCC over a small
window, the best half of the neighbours that see the pixel, winner-take-all
over fronto-parallel and ground-parallel planes with a parabolic sub-plane
refinement), the geometric consistency count, and `stereo_depths`, which
runs them over every frame. posejax.synth.depth_fill cleans the depths and
posejax.synth.dense turns them into the textured mesh (the pipeline is in
its docstring and docs/synthesis.md).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from posejax.camera import Pinhole
from posejax.synth.dense_config import DenseConfig
from posejax.synth.stereo_views import Views, relative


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
               heights: tuple[float, float], cfg: DenseConfig):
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
