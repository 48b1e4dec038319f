"""Textured geometry: quads, boxes, prisms and blobs packed into atlases.

Every textured surface gets its own region of a shared atlas image, so a
whole scene is a handful of draw calls (one per atlas) however many
buildings it holds, and no two surfaces share texels (no repetition for SfM
to confuse). UVs follow glTF/pyrender: v = 0 is the image's bottom row.
"""

from __future__ import annotations

import dataclasses

import numpy as np


class Atlas:
  """Shelf-packs images into one texture, `width` wide; height grows."""

  def __init__(self, width: int = 4096, pad: int = 2):
    self.width, self.pad = width, pad
    self._items: list[tuple[int, int, np.ndarray]] = []
    self._x = self._y = self._shelf_h = 0

  def add(self, img: np.ndarray) -> tuple[int, int, int, int]:
    """Places img; returns its pixel box (x, y, w, h) in the atlas."""
    h, w = img.shape[:2]
    if w + 2 * self.pad > self.width:
      raise ValueError(f"texture {w}px wide does not fit a {self.width}px atlas")
    if self._x + w + 2 * self.pad > self.width:
      self._x, self._y = 0, self._y + self._shelf_h
      self._shelf_h = 0
    x, y = self._x + self.pad, self._y + self.pad
    self._items.append((x, y, img))
    self._x += w + 2 * self.pad
    self._shelf_h = max(self._shelf_h, h + 2 * self.pad)
    return x, y, w, h

  @property
  def height(self) -> int:
    return self._y + self._shelf_h

  def image(self) -> np.ndarray:
    out = np.zeros((max(1, self.height), self.width, 3), np.uint8)
    for x, y, img in self._items:
      h, w = img.shape[:2]
      # Edge padding so mipmaps do not bleed a neighbour's colour in.
      out[y - self.pad:y + h + self.pad, x - self.pad:x + w + self.pad] = np.pad(
          img, ((self.pad, self.pad), (self.pad, self.pad), (0, 0)), mode="edge")
    return out


@dataclasses.dataclass
class Part:
  """Triangles with per-vertex normals and UVs into one texture."""
  positions: np.ndarray  # [V, 3] float32
  normals: np.ndarray    # [V, 3]
  uvs: np.ndarray        # [V, 2]
  faces: np.ndarray      # [F, 3] int32
  texture: np.ndarray    # [H, W, 3] uint8
  roughness: float = 0.9
  emissive: bool = False


class Builder:
  """Accumulates geometry whose UVs point into boxes of one Atlas.

  UVs are resolved in `build()`, once the atlas has its final height.
  """

  def __init__(self, atlas: Atlas):
    self.atlas = atlas
    self._pos, self._nrm, self._uvl, self._box, self._faces = [], [], [], [], []
    self._n = 0

  def texture(self, img: np.ndarray):
    return self.atlas.add(img)

  def add(self, positions, normals, uv_local, box, faces) -> None:
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    self._pos.append(positions)
    self._nrm.append(np.broadcast_to(np.asarray(normals, np.float64),
                                     positions.shape))
    self._uvl.append(np.asarray(uv_local, np.float64).reshape(-1, 2))
    self._box.append(np.broadcast_to(np.asarray(box, np.float64),
                                     (len(positions), 4)))
    self._faces.append(np.asarray(faces, np.int64).reshape(-1, 3) + self._n)
    self._n += len(positions)

  def quad(self, p0, p1, p2, p3, box, uv=((0, 0), (1, 0), (1, 1), (0, 1))):
    """Quad p0 (bottom-left), p1, p2, p3 seen from its front (CCW)."""
    pts = np.asarray([p0, p1, p2, p3], np.float64)
    n = np.cross(pts[1] - pts[0], pts[3] - pts[0])
    n /= np.linalg.norm(n)
    self.add(pts, n, uv, box, [[0, 1, 2], [0, 2, 3]])

  def box(self, center, size, yaw_rad: float, faces: dict) -> None:
    """Axis box on the ground plane rotated by yaw about z.

    center: (x, y, z_bottom); size: (sx, sy, sz); faces maps 'front' (-y),
    'back' (+y), 'left' (-x), 'right' (+x), 'top' to atlas boxes; missing
    faces are not built (walls against a neighbour, unseen bottoms).
    """
    cx, cy, z0 = center
    sx, sy, sz = size
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s], [s, c]])

    def w(lx, ly, z):
      xy = rot @ [lx, ly]
      return [cx + xy[0], cy + xy[1], z0 + z]

    hx, hy = sx / 2, sy / 2
    corners = {
        "front": (w(-hx, -hy, 0), w(hx, -hy, 0), w(hx, -hy, sz), w(-hx, -hy, sz)),
        "right": (w(hx, -hy, 0), w(hx, hy, 0), w(hx, hy, sz), w(hx, -hy, sz)),
        "back": (w(hx, hy, 0), w(-hx, hy, 0), w(-hx, hy, sz), w(hx, hy, sz)),
        "left": (w(-hx, hy, 0), w(-hx, -hy, 0), w(-hx, -hy, sz), w(-hx, hy, sz)),
        "top": (w(-hx, -hy, sz), w(hx, -hy, sz), w(hx, hy, sz), w(-hx, hy, sz)),
    }
    for name, box in faces.items():
      self.quad(*corners[name], box)

  def prism(self, center, radius: float, height: float, sides: int, box,
            top_box=None) -> None:
    """A vertical n-gon prism (posts, trunks, basins); the side texture
    wraps once around it."""
    cx, cy, z0 = center
    ang = np.linspace(0, 2 * np.pi, sides + 1)
    for i in range(sides):
      a0, a1 = ang[i], ang[i + 1]
      p0 = [cx + radius * np.cos(a0), cy + radius * np.sin(a0), z0]
      p1 = [cx + radius * np.cos(a1), cy + radius * np.sin(a1), z0]
      u0, u1 = i / sides, (i + 1) / sides
      self.quad(p0, p1, [p1[0], p1[1], z0 + height], [p0[0], p0[1], z0 + height],
                box, uv=((u0, 0), (u1, 0), (u1, 1), (u0, 1)))
    if top_box is not None:
      pts = [[cx, cy, z0 + height]] + [
          [cx + radius * np.cos(a), cy + radius * np.sin(a), z0 + height]
          for a in ang[:-1]]
      uv = [[0.5, 0.5]] + [[0.5 + 0.5 * np.cos(a), 0.5 + 0.5 * np.sin(a)]
                           for a in ang[:-1]]
      faces = [[0, 1 + i, 1 + (i + 1) % sides] for i in range(sides)]
      self.add(pts, [0, 0, 1], uv, top_box, faces)

  def blob(self, rng, center, radii, box, subdiv: int = 2,
           bumpiness: float = 0.15) -> None:
    """A lumpy ellipsoid (tree crowns, bushes), flat-shaded, each face
    textured by a planar projection along its dominant axis."""
    verts, tris = _icosphere(subdiv)
    bump = 1 + bumpiness * rng.uniform(-1, 1, len(verts))
    pts = verts * bump[:, None] * np.asarray(radii) + np.asarray(center)
    tri_pts = pts[tris]  # [F, 3, 3]
    n = np.cross(tri_pts[:, 1] - tri_pts[:, 0], tri_pts[:, 2] - tri_pts[:, 0])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    local = (tri_pts - np.asarray(center)) / (2 * np.max(radii)) + 0.5
    axis = np.argmax(np.abs(n), -1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # drop the dominant axis
    uv = np.take_along_axis(local, keep[:, None, :], axis=-1)
    f = len(tris)
    self.add(tri_pts.reshape(-1, 3), np.repeat(n, 3, axis=0), uv.reshape(-1, 2),
             box, np.arange(3 * f).reshape(f, 3))

  def build(self, roughness: float = 0.9) -> Part:
    if not self._pos:
      raise ValueError("empty builder")
    uvl, box = np.concatenate(self._uvl), np.concatenate(self._box)
    H = self.atlas.height  # pylint: disable=invalid-name
    uu = (box[:, 0] + uvl[:, 0] * box[:, 2]) / self.atlas.width
    vv = 1.0 - (box[:, 1] + (1.0 - uvl[:, 1]) * box[:, 3]) / H
    return Part(np.concatenate(self._pos).astype(np.float32),
                np.concatenate(self._nrm).astype(np.float32),
                np.stack([uu, vv], -1).astype(np.float32),
                np.concatenate(self._faces).astype(np.int32),
                self.atlas.image(), roughness)


def _icosphere(subdiv: int):
  t = (1 + 5 ** 0.5) / 2
  v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
       [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
  f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
       [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
       [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
       [8, 6, 7], [9, 8, 1]]
  verts = [np.asarray(p, np.float64) / np.linalg.norm(p) for p in v]
  for _ in range(subdiv):
    cache, nf = {}, []

    def mid(a, b):
      key = (min(a, b), max(a, b))
      if key not in cache:
        m = verts[a] + verts[b]
        verts.append(m / np.linalg.norm(m))
        cache[key] = len(verts) - 1
      return cache[key]

    for a, b, c in f:
      ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
      nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    f = nf
  return np.asarray(verts), np.asarray(f)


def ground_part(texture: np.ndarray, x0: float, y0: float, x1: float,
                y1: float, z: float = 0.0) -> Part:
  """One quad for the ground, texture row 0 at y1 (north up in the image)."""
  pos = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float32)
  uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
  return Part(pos, np.tile([0, 0, 1], (4, 1)).astype(np.float32), uv,
              np.array([[0, 1, 2], [0, 2, 3]], np.int32), texture, 0.95)
