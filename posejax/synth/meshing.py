"""Per-view meshes: each train frame's filtered depth grid as textured
triangles, under the face budget.

The "views" surface of posejax.synth.dense (the default, "fused", is
posejax.synth.fusion's): views are visited richest first and a pixel an
already kept view explains is dropped (`drop_redundant`), then each view's
kept depth grid is meshed at the finest stride that fits
DenseConfig.max_faces, with quads across an occlusion edge dropped.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from posejax.camera import Pinhole
from posejax.synth import stereo
from posejax.synth.dense_config import DenseConfig
from posejax.synth.stereo_views import Views, relative


def drop_redundant(views: Views, depths: np.ndarray, cfg: DenseConfig,
                   progress=True, stride: int = 1) -> np.ndarray:
  """[N, H, W] bool: the pixels each view's mesh keeps.

  Views are visited richest first; a pixel whose surface an already kept
  view explains (same consistency test, one confirming view) is dropped, then
  the kept set is grown by one pixel so neighbouring patches overlap instead
  of leaving cracks.

  With stride > 1 (DenseConfig.dedupe_drawn), "explains" means what that
  view's mesh at `stride` will draw (`mesh_cover`), not its kept pixels: a
  scatter of kept pixels between which no grid quad closes draws nothing,
  and a later view that dropped the same surface left it open to the sky.
  It closes most holes (courtyard: 1.6 % to 0.5 % of a photo in enclosed
  holes, with planar filling), but the overlapping patches it keeps cost
  stadium GoogLePose-dagger position in every seed tried, so it is off by
  default (docs/synthesis.md, docs/training.md).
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
      seen = np.asarray(stereo.consistent_count(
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
    kept_depth[i] = np.where(mesh_cover(keep[i], stride), depths[i], 0.0)
    done.append(int(i))
  return keep


def mesh_cover(keep: np.ndarray, stride: int) -> np.ndarray:
  """[H, W] bool: the pixels a view's grid mesh at `stride` draws (those
  inside a grid quad whose four corners are kept; depth jumps ignored)."""
  if stride <= 1:
    return keep
  h, w = keep.shape
  k = keep[::stride, ::stride]
  quad = k[:-1, :-1] & k[1:, :-1] & k[:-1, 1:] & k[1:, 1:]
  drawn = np.kron(quad, np.ones((stride, stride), bool))[:h, :w]
  out = np.zeros_like(keep)
  out[:drawn.shape[0], :drawn.shape[1]] = drawn
  return out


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


def mesh_stride(keep, cfg: DenseConfig, least: int = 1) -> int:
  """The finest grid stride (>= least) whose meshes fit cfg.max_faces."""
  stride = least
  while _count_faces(keep, stride) > cfg.max_faces and stride < 16:
    stride += 1
  return stride


def mesh_views(views: Views, depths, keep, cfg: DenseConfig, least: int = 1):
  """Per-view meshes under the face budget: list of (verts, uv, faces)."""
  stride = mesh_stride(keep, cfg, least)
  # Slanted ground seen at a grazing angle needs slack (stadium coverage
  # 0.84 -> 0.91); too much lets triangles bridge occlusion edges (fox:
  # 2.4 dB lower PSNR). docs/synthesis.md has both measurements.
  max_jump = cfg.jump_base + cfg.jump_per_stride * stride
  meshes = [grid_mesh(depths[i], keep[i], views.cam, views.r_wc[i],
                      views.p[i], stride, max_jump)
            for i in range(len(views.names))]
  return meshes, stride


def view_meshes(views: Views, depths, cfg: DenseConfig, progress):
  """(keep, per-view meshes, stride) of the "views" surface."""
  # With dedupe_drawn the dedupe depends on the stride and the stride on
  # the dedupe: the pixel-level pass finds a stride; dedupe against what
  # meshes at it draw keeps more pixels, which may need a coarser one
  # (stadium: 3, then 4, then stable).
  keep = drop_redundant(views, depths, cfg, progress)
  stride = mesh_stride(keep, cfg)
  if cfg.dedupe_drawn:
    for _ in range(3):
      keep = drop_redundant(views, depths, cfg, progress, stride)
      coarser = mesh_stride(keep, cfg, least=stride)
      if coarser == stride:
        break
      stride = coarser
  meshes, stride = mesh_views(views, depths, keep, cfg, least=stride)
  return keep, meshes, stride
