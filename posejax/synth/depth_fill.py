"""Depth maps cleaned for meshing: a median against plane-sized steps, small
holes filled, and enclosed holes whose rim is one plane filled with it.

posejax.synth.dense applies them in that order to stereo's consistent
depths (posejax.synth.stereo) before it meshes or fuses them.
"""

from __future__ import annotations

import numpy as np

from posejax import imaging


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


def fill_planar(depth: np.ndarray, tol: float, max_fraction: float,
                rim_px: int = 2) -> np.ndarray:
  """Fills each enclosed hole whose rim is one plane with that plane.

  Plain plaster or paint has no texture for NCC, so a facade comes out of
  the sweep with holes far wider than `fill_holes` reaches, and the sky box
  showed through them in synthesized photos (the courtyard,
  docs/synthesis.md). A plane's inverse depth is affine in the pixel
  coordinates, so a hole whose rim of valid pixels fits 1/d = a u + b v + c
  (median relative residual <= tol, 90th percentile <= 3 tol) is taken to
  be that plane and filled. A hole that touches the image border may be sky
  and is left; so is one whose rim spans two surfaces (a corner, a roof
  line against a farther wall), since no one plane fits it.
  """
  from scipy import ndimage  # pylint: disable=g-import-not-at-top
  valid = depth > 0
  holes, count, edge = imaging.enclosed_regions(~valid)
  if not count or tol <= 0:
    return depth
  h, w = depth.shape
  border = set(edge.tolist())
  inv = np.where(valid, 1.0 / np.maximum(depth, 1e-9), 0.0)
  out = depth.astype(np.float32, copy=True)
  for k, box in enumerate(ndimage.find_objects(holes), start=1):
    if k in border or box is None:
      continue
    y0, y1 = max(box[0].start - rim_px, 0), min(box[0].stop + rim_px, h)
    x0, x1 = max(box[1].start - rim_px, 0), min(box[1].stop + rim_px, w)
    hole = holes[y0:y1, x0:x1] == k
    if hole.sum() > max_fraction * h * w:
      continue
    rim = ndimage.binary_dilation(hole, iterations=rim_px) & valid[y0:y1, x0:x1]
    if rim.sum() < 8:
      continue
    v, u = np.mgrid[y0:y1, x0:x1] + 0.5
    a = np.stack([u[rim], v[rim], np.ones(int(rim.sum()))], -1)
    b = inv[y0:y1, x0:x1][rim]
    plane = np.linalg.lstsq(a, b, rcond=None)[0]
    rel = np.abs(a @ plane - b) / b
    if np.median(rel) > tol or np.percentile(rel, 90) > 3 * tol:
      continue
    fill = np.stack([u[hole], v[hole], np.ones(int(hole.sum()))], -1) @ plane
    if (fill <= 0).any():  # the plane passes behind the camera: not a wall
      continue
    out[y0:y1, x0:x1][hole] = 1.0 / fill
  return out
