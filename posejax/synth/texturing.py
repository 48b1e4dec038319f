"""Which frame textures each face of the fused surface (posejax.synth.fusion).

A face is textured by the frame that sees it best: all three corners
inside its image, its front turned to the frame, not hidden behind the
surface as that frame sees it, most frontal and nearest first (Waechter et
al. 2014 without their seam levelling). The runners-up are kept, so that a
frame can be left out (fidelity's leave-one-out) without a new build.
Faces are then written per frame, with UVs into that frame's texture: the
layout DenseModel stores and renders.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from posejax.camera import Pinhole
from posejax.synth.dense_config import DenseConfig
from posejax.synth.stereo_views import Views


def surface_depths(verts, faces, views: Views) -> np.ndarray:
  """[N, H, W] depth of the fused surface seen from each view (0: none),
  rendered at the depth-map resolution for the occlusion test."""
  import pyrender  # pylint: disable=g-import-not-at-top
  from posejax import render  # pylint: disable=g-import-not-at-top
  scene = pyrender.Scene()
  # Both sides drawn: a view that sees a face from behind is occluded by
  # it all the same.
  material = pyrender.MetallicRoughnessMaterial(doubleSided=True)
  scene.add(pyrender.Mesh([pyrender.Primitive(
      positions=verts, indices=faces.astype(np.int32), material=material)]))
  span = float(np.linalg.norm(verts.max(0) - verts.min(0)))
  out = np.zeros((len(views.names), views.cam.height, views.cam.width),
                 np.float32)
  with render.Renderer(views.cam, znear=1e-3 * span, zfar=100.0 * span) as r:
    for i in range(len(views.names)):
      out[i] = r.render(scene, views.r_wc[i], views.p[i], flat=True)[1]
  return out


def rank_views(verts, faces, views: Views, seen_depth: np.ndarray,
               min_cos: float, occlusion_tol: float, keep: int = 3,
               margin_px: float = 1.0) -> np.ndarray:
  """[F, keep] the views that may texture each face, best first (-1: none).

  A view qualifies when all three corners project inside its image, the
  face turns its front to it at more than acos(min_cos) and its centre is
  not behind the surface the view sees. Of those, the most frontal at the
  nearest distance ranks first (score cos / distance: a frame's pixel
  footprint on the face grows with both). The runners-up let a frame be
  left out of texturing (fidelity's leave-one-out) without a new build.
  """
  cam = views.cam
  if not len(faces):
    return np.zeros((0, min(keep, len(views.names))), np.int32)
  corners = jnp.asarray(np.asarray(verts, np.float32)[faces])  # [F, 3, 3]
  intr = jnp.asarray([cam.fx, cam.fy, cam.cx, cam.cy], jnp.float32)
  out = _rank(corners, jnp.asarray(seen_depth, jnp.float32),
              jnp.asarray(views.r_wc, jnp.float32),
              jnp.asarray(views.p, jnp.float32), intr,
              jnp.float32(min_cos), jnp.float32(occlusion_tol),
              jnp.float32(margin_px), keep=min(keep, len(views.names)))
  return np.asarray(out, np.int32)


@functools.partial(jax.jit, static_argnames=("keep",))
def _rank(corners, seen, r_wc, p, intr, min_cos, tol, margin, *, keep):
  fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
  h, w = seen.shape[1:]
  a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
  centre = (a + b + c) / 3.0
  n = jnp.cross(b - a, c - a)
  n = n / jnp.maximum(jnp.linalg.norm(n, axis=1, keepdims=True), 1e-12)

  def project(x, i):
    x_c = (x - p[i]) @ r_wc[i]
    z = x_c[:, 2]
    safe = jnp.where(z > 1e-9, z, 1.0)
    return x_c[:, 0] / safe * fx + cx, x_c[:, 1] / safe * fy + cy, z

  def score(i):
    to_cam = p[i] - centre
    dist = jnp.maximum(jnp.linalg.norm(to_cam, axis=1), 1e-12)
    cos = (n * to_cam).sum(1) / dist
    ok = cos > min_cos
    for corner in (a, b, c):
      u, v, z = project(corner, i)
      ok &= ((z > 1e-9) & (u >= margin) & (u <= w - margin)
             & (v >= margin) & (v <= h - margin))
    u, v, z = project(centre, i)
    front = seen[i][jnp.clip(v.astype(jnp.int32), 0, h - 1),
                    jnp.clip(u.astype(jnp.int32), 0, w - 1)]
    ok &= (front > 0) & (z <= front * (1.0 + tol))
    return jnp.where(ok, cos / dist, 0.0)

  def body(i, best):
    scores, index = best
    s = jnp.concatenate([scores, score(i)[:, None]], 1)
    k = jnp.concatenate([index, jnp.full((len(centre), 1), i)], 1)
    top, pick = jax.lax.top_k(s, keep)
    return top, jnp.take_along_axis(k, pick, 1)

  init = (jnp.zeros((len(centre), keep), jnp.float32),
          jnp.full((len(centre), keep), -1, jnp.int32))
  scores, index = jax.lax.fori_loop(0, r_wc.shape[0], body, init)
  return jnp.where(scores > 0, index, -1)


def subdivide(verts, faces, which: np.ndarray):
  """(vertices, faces, children): the faces in `which` split in four at
  their edge midpoints, the children appended after the other faces.

  Decimation leaves a flat floor in triangles metres long, and a triangle
  no single frame sees whole gets no texture; its quarters may. The
  midpoints lie on the (flat) face, so the surface does not move.
  """
  keep = faces[~which]
  split = faces[which]
  if not len(split):
    return verts, faces, np.zeros(0, np.int64)
  a, b, c = split[:, 0], split[:, 1], split[:, 2]
  n = len(verts)
  m = len(split)
  mids = np.concatenate([(verts[a] + verts[b]) / 2, (verts[b] + verts[c]) / 2,
                         (verts[c] + verts[a]) / 2])
  ab, bc, ca = (n + np.arange(m) + k * m for k in range(3))
  children = np.concatenate([np.stack(t, -1) for t in (
      (a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
  out = np.concatenate([keep, children])
  return (np.concatenate([verts, mids.astype(verts.dtype)]), out,
          np.arange(len(keep), len(out)))


def owners(ranking: np.ndarray, leave_out: int | None = None) -> np.ndarray:
  """[F] the view texturing each face: its first-ranked view other than
  `leave_out` (-1: none left)."""
  if leave_out is None:
    return ranking[:, 0].astype(np.int64)
  out = np.full(len(ranking), -1, np.int64)
  for k in range(ranking.shape[1] - 1, -1, -1):
    pick = (ranking[:, k] >= 0) & (ranking[:, k] != leave_out)
    out[pick] = ranking[pick, k]
  return out


def per_view_meshes(verts, faces, owner, cam: Pinhole, r_wc, p):
  """The faces grouped by their view, in DenseModel's layout: per view
  (vertices [V, 3], uv [V, 2] into that view's texture, faces [F, 3])."""
  out = []
  for i in range(len(r_wc)):
    mine = faces[owner == i]
    used, local = np.unique(mine, return_inverse=True)
    v = verts[used].astype(np.float64)
    x = (v - p[i]) @ r_wc[i]
    u = x[:, 0] / x[:, 2] * cam.fx + cam.cx
    t = x[:, 1] / x[:, 2] * cam.fy + cam.cy
    uv = np.stack([u / cam.width, 1.0 - t / cam.height], -1)
    out.append((verts[used].astype(np.float32), uv.astype(np.float32),
                local.reshape(-1, 3).astype(np.int32)))
  return out


def textured(verts, faces, views: Views, voxel: float, cfg: DenseConfig,
             seen=None):
  """(vertices, faces, ranking, seen) of the faces some frame can texture,
  long untextured faces quartered (up to three times) until one can.

  seen: what each view sees of the surface (surface_depths), when known.
  """
  if seen is None:
    seen = surface_depths(verts, faces, views)
  ranking = rank_views(verts, faces, views, seen, cfg.texture_min_cos,
                       cfg.occlusion_tol)
  for _ in range(3):
    a, b, c = (verts[faces[:, k]] for k in range(3))
    longest = np.max([np.linalg.norm(a - b, axis=1),
                      np.linalg.norm(b - c, axis=1),
                      np.linalg.norm(c - a, axis=1)], axis=0)
    which = (ranking[:, 0] < 0) & (longest > 2 * voxel)
    if not which.any():
      break
    verts, faces, children = subdivide(verts, faces, which)
    # The surface did not move, so what each view sees (seen) holds.
    ranking = np.concatenate([ranking[~which], rank_views(
        verts, faces[children], views, seen, cfg.texture_min_cos,
        cfg.occlusion_tol)])
  # Still untextured: back faces, occluded ones, or seen whole by no frame.
  textured = ranking[:, 0] >= 0
  return verts, faces[textured], ranking[textured], seen
