"""One fused surface from every view's depth map, textured by the frames.

The per-view meshes of posejax.synth.dense keep each frame's own noisy depth
grid; where a real capture's depth is noisy (fur, wallpaper, a floor seen
from above) the grids of neighbouring frames overlap and cut through one
another, and the renders show spiky fins (docs/synthesis.md, "A fused
surface"). Here the filtered depth maps are fused into one truncated signed
distance volume (Curless & Levoy 1996; KinectFusion's projective form), in
JAX, so free space seen by one view carves the wrong depth of another; one
surface is extracted with marching cubes (scikit-image), decimated to the
face budget (fast-simplification), and every triangle is textured by the
frame that sees it best (posejax.synth.texturing).

The result is written in DenseModel's per-view layout (each view's
triangles carry UVs into that view's texture), so the renderer, the atlas
and the sampler are unchanged.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from posejax.camera import Pinhole
from posejax.synth import texturing
from posejax.synth.dense_config import DenseConfig, DenseError
from posejax.synth.stereo_views import Views


@dataclasses.dataclass
class Volume:
  """A TSDF on a regular grid: sample k sits at origin + (k + 0.5) voxel."""
  tsdf: np.ndarray     # [X, Y, Z] float32 in [-1, 1]
  weight: np.ndarray   # [X, Y, Z] float32, views that updated the sample
  origin: np.ndarray   # [3]
  voxel: float


def surface_bounds(views: Views, depths: np.ndarray) -> np.ndarray:
  """[2, 3] world box of the depth maps' points (0.5th-99.5th percentile,
  so a few stray depths do not stretch the grid)."""
  pts = [back_project(views.cam, views.r_wc[i], views.p[i], depths[i])
         for i in range(len(depths))]
  pts = np.concatenate(pts)
  if len(pts) < 10:
    raise DenseError("too few depth pixels to fuse a surface")
  stride = max(1, len(pts) // 2_000_000)
  return np.percentile(pts[::stride], [0.5, 99.5], axis=0)


def back_project(cam: Pinhole, r_wc, p, depth) -> np.ndarray:
  v, u = np.nonzero(depth > 0)
  ray = np.stack([(u + 0.5 - cam.cx) / cam.fx, (v + 0.5 - cam.cy) / cam.fy,
                  np.ones(len(u))], -1) * depth[v, u][:, None]
  return ray @ r_wc.T + p


def grid_for(bounds: np.ndarray, voxel: float, pad: int = 3):
  """(origin, shape) of a grid of `voxel` covering bounds with pad voxels."""
  origin = bounds[0] - pad * voxel
  shape = np.ceil((bounds[1] - bounds[0]) / voxel).astype(int) + 2 * pad
  return origin, tuple(int(s) for s in np.maximum(shape, 2))


def band_maps(cam: Pinhole, depths: np.ndarray, rel_band: float,
              min_band: float, min_cos: float = 0.15) -> np.ndarray:
  """[N, H, W] truncation band per pixel, in depth along the ray.

  A projective TSDF measures distance along the ray, which on a surface
  seen at incidence cos is 1/cos times the distance to it: a floor seen at
  a grazing angle got a band thinner than a voxel, its zero crossing fell
  between samples, and the floor in front of every camera went missing
  (stadium). So the band is min_band / cos (cos from the depth map's own
  normal, at least min_cos), or rel_band of the depth where that is more.
  """
  v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
  rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                   np.ones_like(u)], -1)
  unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
  out = np.zeros(depths.shape, np.float32)
  for i, d in enumerate(depths):
    pts = rays * d[..., None]
    n = np.cross(np.gradient(pts, axis=1), np.gradient(pts, axis=0))
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    cos = np.clip(np.abs((n * unit).sum(-1)), min_cos, 1.0)
    out[i] = np.maximum(rel_band * d, min_band / cos)
  return out


def _integrate_one(tsdf, weight, centres, depth_band, r_wc, p, intr):
  fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
  h, w = depth_band.shape[:2]
  # Written out: XLA:CPU runs a [..., 3] x [3, 3] matmul far slower than
  # the nine multiply-adds.
  d0, d1, d2 = (centres[..., k] - p[k] for k in range(3))
  xc, yc, z = (d0 * r_wc[0, k] + d1 * r_wc[1, k] + d2 * r_wc[2, k]
               for k in range(3))
  inv = 1.0 / jnp.where(z > 1e-6, z, 1.0)
  u = jnp.floor(xc * inv * fx + cx).astype(jnp.int32)
  v = jnp.floor(yc * inv * fy + cy).astype(jnp.int32)
  inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
  # One gather of (depth, band): XLA:CPU pays per gather, not per value.
  both = depth_band[jnp.clip(v, 0, h - 1), jnp.clip(u, 0, w - 1)]
  d = both[..., 0]
  # Projective distance along the ray; the band (band_maps) scales with
  # depth because a pixel's depth error does (stereo: relative, not
  # absolute) and spans a few voxels across the surface so that its zero
  # crossing is sampled.
  band = both[..., 1]
  sdf = d - z
  upd = inside & (d > 0) & (sdf > -band)
  t = jnp.clip(sdf / jnp.maximum(band, 1e-9), -1.0, 1.0)
  new_w = weight + upd
  tsdf = jnp.where(upd, (tsdf * weight + t) / jnp.maximum(new_w, 1.0), tsdf)
  return tsdf, new_w


@jax.jit
def _integrate_slab(centres, depth_bands, r_wc, p, intr):
  def body(i, carry):
    return _integrate_one(*carry, centres, depth_bands[i], r_wc[i], p[i],
                          intr)
  init = (jnp.ones(centres.shape[:3], jnp.float32),
          jnp.zeros(centres.shape[:3], jnp.float32))
  return jax.lax.fori_loop(0, depth_bands.shape[0], body, init)


def integrate(views: Views, depths: np.ndarray, origin, shape, voxel: float,
              rel_band: float, slab_voxels: int = 2_000_000) -> Volume:
  """Fuses every view's depth map into a TSDF over the grid.

  Processed in slabs of x so that the [X, Y, Z, 3] sample centres never sit
  in memory at once (a 16M-voxel grid would need 190 MB for them alone).
  """
  cam = views.cam
  intr = jnp.asarray([cam.fx, cam.fy, cam.cx, cam.cy], jnp.float32)
  tsdf = np.ones(shape, np.float32)
  weight = np.zeros(shape, np.float32)
  ys = origin[1] + (np.arange(shape[1]) + 0.5) * voxel
  zs = origin[2] + (np.arange(shape[2]) + 0.5) * voxel
  bands = band_maps(cam, depths, rel_band, min_band=3 * voxel)
  dbj = jnp.asarray(np.stack([depths, bands], -1), jnp.float32)
  rj = jnp.asarray(views.r_wc, jnp.float32)
  pj = jnp.asarray(views.p, jnp.float32)
  slab = int(np.clip(slab_voxels // (shape[1] * shape[2]), 1, shape[0]))
  for x0 in range(0, shape[0], slab):
    x1 = min(x0 + slab, shape[0])
    xs = origin[0] + (np.arange(x0, x1) + 0.5) * voxel
    # Padded to a full slab so the jitted step compiles once.
    xs = np.concatenate([xs, np.full(slab - (x1 - x0), xs[-1])])
    centres = jnp.asarray(np.stack(np.meshgrid(xs, ys, zs, indexing="ij"),
                                   -1), jnp.float32)
    t, wt = _integrate_slab(centres, dbj, rj, pj, intr)
    tsdf[x0:x1] = np.asarray(t)[:x1 - x0]
    weight[x0:x1] = np.asarray(wt)[:x1 - x0]
  return Volume(tsdf, weight, np.asarray(origin, np.float64), float(voxel))


def extract(volume: Volume, min_weight: float):
  """(vertices [V, 3] world, faces [F, 3]) of the zero level set, each
  face wound counter-clockwise seen from the free side (tsdf > 0), so back
  faces are those seen from inside the surface."""
  from skimage import measure  # pylint: disable=g-import-not-at-top
  seen = volume.weight >= min_weight
  if not seen.any() or volume.tsdf[seen].min() >= 0 or (
      volume.tsdf[seen].max() <= 0):
    raise DenseError("the fused volume holds no surface (no zero crossing "
                     f"among samples seen by >= {min_weight:g} views)")
  verts, faces, _, _ = measure.marching_cubes(
      volume.tsdf, level=0.0, allow_degenerate=False)
  # Unseen samples hold the initial +1: a vertex interpolated from one of
  # them closes the surface against space no view has looked at, so its
  # faces go. Each vertex lies on a grid edge; both ends must be seen.
  lo = np.floor(verts + 1e-6).astype(np.int64)
  hi = np.minimum(np.ceil(verts - 1e-6).astype(np.int64),
                  np.asarray(seen.shape) - 1)
  ok_vert = seen[tuple(lo.T)] & seen[tuple(hi.T)]
  faces = faces[ok_vert[faces].all(1)]
  used, faces = np.unique(faces, return_inverse=True)
  faces = faces.reshape(-1, 3).astype(np.int64)
  world = volume.origin + (verts[used] + 0.5) * volume.voxel
  if not len(faces):
    raise DenseError("marching cubes found no faces in the fused volume")
  return world.astype(np.float32), orient(volume, world, faces)


def orient(volume: Volume, world, faces) -> np.ndarray:
  """faces wound so each normal points up the tsdf (to the free side)."""
  faces = np.array(faces, np.int64)
  world = np.asarray(world, np.float64)
  a, b, c = (world[faces[:, k]] for k in range(3))
  n = np.cross(b - a, c - a)
  n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
  centre = (a + b + c) / 3.0
  step = 0.5 * volume.voxel
  ahead = _sample(volume, centre + step * n)
  behind = _sample(volume, centre - step * n)
  flip = ahead < behind
  faces[flip] = faces[flip][:, [0, 2, 1]]
  return faces


def decimate(verts, faces, max_faces: int):
  """(vertices, faces) simplified to at most max_faces by quadric edge
  collapse (fast-simplification): marching cubes spends two triangles per
  voxel on a flat floor, where a few large ones say the same."""
  if len(faces) <= max_faces:
    return verts, faces
  import fast_simplification  # pylint: disable=g-import-not-at-top
  target = 1.0 - 0.98 * max_faces / len(faces)
  v, f = fast_simplification.simplify(
      np.asarray(verts, np.float32), np.asarray(faces, np.int32),
      target_reduction=target)
  return np.asarray(v, np.float32), np.asarray(f, np.int64)


def _sample(volume: Volume, pts: np.ndarray) -> np.ndarray:
  from scipy import ndimage  # pylint: disable=g-import-not-at-top
  idx = (pts - volume.origin) / volume.voxel - 0.5
  return ndimage.map_coordinates(volume.tsdf, idx.T, order=1, mode="nearest")


def fused_meshes(views: Views, depths: np.ndarray, cfg: DenseConfig,
                 progress: bool = True):
  """(per-view meshes, surface, info dict): the fused, view-textured
  surface under cfg.max_faces faces; `surface` holds its vertices, faces
  and per-face view ranking (texturing.rank_views) for
  DenseModel.leave_out.

  The voxel is the coarser of the depth maps' own footprint (a pixel at
  the median depth) and what cfg.max_voxels allows over the surface's box;
  the surface is then decimated to cfg.max_faces, its long untextured
  faces quartered (texturing.textured), and decimated harder if that
  overshot.
  """
  bounds = surface_bounds(views, depths)
  extent = np.maximum(bounds[1] - bounds[0], 1e-9)
  median_depth = float(np.median(depths[depths > 0]))
  footprint = median_depth / views.cam.fx
  voxel = max(footprint, float(np.prod(extent) / cfg.max_voxels) ** (1 / 3))
  origin, shape = grid_for(bounds, voxel)
  volume = integrate(views, depths, origin, shape, voxel, cfg.tsdf_band)
  surface_verts, surface_faces = extract(volume, cfg.tsdf_min_weight)
  extracted = len(surface_faces)
  # Faces no frame can texture (the far sides of stands and blobs, hidden
  # behind the visible surface) go first, or decimation spends the face
  # budget on them: on the stadium half the budget went unseen.
  surface_verts, surface_faces, _, seen = texturing.textured(
      surface_verts, surface_faces, views, voxel, cfg)
  visible = len(surface_faces)
  # Quartering untextured faces adds faces: decimate harder if it overshot.
  target = cfg.max_faces
  for attempt in range(3):
    verts, faces = decimate(surface_verts, surface_faces, target)
    faces = orient(volume, verts, faces)
    decimated = len(faces)
    # Decimation moves the surface by a fraction of a voxel, well within
    # the occlusion test's slack: what the views see of it holds.
    verts, faces, ranking, _ = texturing.textured(verts, faces, views,
                                                  voxel, cfg, seen)
    if len(faces) <= cfg.max_faces or attempt == 2:
      break
    target = int(0.97 * target * cfg.max_faces / len(faces))
  owner = texturing.owners(ranking)
  info = {"voxel": voxel, "grid": list(shape), "extracted_faces": extracted,
          "visible_faces": visible, "decimated_faces": decimated, "textured_faces": len(faces),
          "tsdf_seen_fraction": float((volume.weight > 0).mean())}
  if progress:
    print(f"fused surface: voxel {voxel:.4g}, grid {shape}, {extracted} "
          f"faces, {visible} visible, {decimated} decimated, {len(faces)} "
          "textured")
  surface = {"surface_vertices": verts,
             "surface_faces": faces.astype(np.int32),
             "surface_views": ranking}
  return (texturing.per_view_meshes(verts, faces, owner, views.cam,
                                    views.r_wc, views.p), surface, info)
