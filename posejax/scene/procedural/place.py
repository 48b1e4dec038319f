"""A procedural place: its textured parts, what is solid, and where to walk.

`Place` is what stadium.py and courtyard.py build and what capture.py
renders. The obstacle test is exact for the primitives the place is made of
(oriented boxes, vertical cylinders, spheres): it answers "is this point
inside a building, stand, board or tree", which is what a synthesis sampler
needs as ground truth.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posejax.scene.procedural import shapes
from posejax.scene.procedural import textures as tx


@dataclasses.dataclass(frozen=True)
class Loop:
  """A closed walking loop: a superellipse |x/a|^n + |y/b|^n = 1 around
  `center`, rescaled so that `laps` laps have the walk's length; the camera
  looks away from `look_from` (towards the structures around the loop)."""
  center: tuple[float, float]
  half: tuple[float, float]
  look_from: tuple[float, float]
  power: float = 4.0
  laps: int = 1
  pitch_deg: float = 0.5  # mean camera pitch: tilt up where walls are tall and near


@dataclasses.dataclass(frozen=True)
class Orbit:
  """A capture that circles `center` looking down at it, the way object
  captures (and ../shared/data/fox) are filmed: the camera goes round at
  `radius`, is raised and lowered between the `heights` (metres), and
  pitches down between `pitch_deg` (its two ends, both negative)."""
  center: tuple[float, float]
  radius: float
  heights: tuple[float, float]
  pitch_deg: tuple[float, float] = (-30.0, -60.0)
  laps: int = 1


@dataclasses.dataclass
class Obstacles:
  boxes: list = dataclasses.field(default_factory=list)      # cx,cy,hx,hy,yaw,z0,z1
  cylinders: list = dataclasses.field(default_factory=list)  # cx,cy,r,z0,z1
  spheres: list = dataclasses.field(default_factory=list)    # cx,cy,cz,r

  def inside(self, points) -> np.ndarray:
    """[N, 3] world points -> [N] bool, True inside any solid."""
    p = np.atleast_2d(np.asarray(points, np.float64))
    hit = np.zeros(len(p), bool)
    for cx, cy, hx, hy, yaw, z0, z1 in self.boxes:
      dx, dy = p[:, 0] - cx, p[:, 1] - cy
      c, s = np.cos(yaw), np.sin(yaw)
      lx, ly = c * dx + s * dy, -s * dx + c * dy
      hit |= ((np.abs(lx) <= hx) & (np.abs(ly) <= hy) & (p[:, 2] >= z0) &
              (p[:, 2] <= z1))
    for cx, cy, r, z0, z1 in self.cylinders:
      hit |= ((np.hypot(p[:, 0] - cx, p[:, 1] - cy) <= r) & (p[:, 2] >= z0) &
              (p[:, 2] <= z1))
    for cx, cy, cz, r in self.spheres:
      hit |= np.linalg.norm(p - [cx, cy, cz], axis=1) <= r
    return hit


@dataclasses.dataclass
class Place:
  name: str
  seed: int
  parts: list            # [shapes.Part]
  obstacles: Obstacles
  extent: tuple[float, float, float, float]  # x0, y0, x1, y1 of the ground
  walkable: tuple[float, float, float, float]  # open area the loops stay in
  loops: dict            # preset -> Loop
  dome_radius: float = 600.0

  def ground_height(self, xy) -> np.ndarray:
    """Ground is the plane z = 0 everywhere."""
    return np.zeros(np.asarray(xy).shape[:-1])

  def is_free(self, points) -> np.ndarray:
    """True where a camera could stand: above ground, inside the walkable
    area and outside every solid."""
    p = np.atleast_2d(np.asarray(points, np.float64))
    x0, y0, x1, y1 = self.walkable
    inside_area = ((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) &
                   (p[:, 1] <= y1) & (p[:, 2] > 0))
    return inside_area & ~self.obstacles.inside(p)

  @property
  def face_count(self) -> int:
    return sum(len(p.faces) for p in self.parts)

  @property
  def texture_bytes(self) -> int:
    return sum(p.texture.nbytes for p in self.parts)


# Building styles: wall material and colour, window layout, frame colour.
STYLES = (
    dict(wall="brick", color=(150, 70, 50), floor_h=3.2, win_spacing=2.6,
         win_w=1.3, win_h=1.6, frame=(235, 235, 230)),
    dict(wall="plaster", color=(215, 200, 165), floor_h=3.0, win_spacing=2.2,
         win_w=1.1, win_h=1.5, frame=(90, 60, 40)),
    dict(wall="panels", color=(170, 170, 165), floor_h=3.5, win_spacing=3.0,
         win_w=2.2, win_h=1.9, frame=(60, 60, 65)),
    dict(wall="plaster", color=(185, 205, 215), floor_h=3.1, win_spacing=2.4,
         win_w=1.2, win_h=1.6, frame=(250, 250, 250)),
    dict(wall="brick", color=(120, 85, 60), floor_h=3.0, win_spacing=2.0,
         win_w=1.0, win_h=1.4, frame=(40, 70, 50)),
    dict(wall="plaster", color=(230, 170, 120), floor_h=3.3, win_spacing=2.8,
         win_w=1.5, win_h=1.7, frame=(245, 240, 225)),
)


class Kit:
  """Adds furniture to a place: each call draws its own textures into the
  atlas and records the solid it occupies."""

  def __init__(self, seed: int, builder: shapes.Builder, obstacles: Obstacles,
               px_per_m: float = 25.0):
    self.seed, self.b, self.obs, self.ppm = seed, builder, obstacles, px_per_m
    self._n = 0
    self._foliage = None

  def _rng(self, kind):
    self._n += 1
    return tx.rng_for(self.seed, kind, str(self._n))

  def building(self, cx, cy, sx, sy, height, yaw=0.0, style=None,
               sides=("front", "back", "left", "right")):
    rng = self._rng("building")
    style = dict(style if style is not None else STYLES[rng.integers(len(STYLES))])
    # Per-building tweaks so two buildings of one style still differ.
    style["color"] = tuple(int(np.clip(c * rng.uniform(0.85, 1.15), 0, 255))
                           for c in style["color"])
    style["win_spacing"] *= rng.uniform(0.9, 1.1)
    faces = {}
    for side in sides:
      width = sx if side in ("front", "back") else sy
      faces[side] = self.b.texture(tx.facade(rng, width, height, self.ppm, style))
    roof = tx.to_u8(tx.stains(rng, tx.plaster(rng, 64, 64, (105, 100, 95)), 4, (3, 10)))
    faces["top"] = self.b.texture(roof)
    self.b.box((cx, cy, 0.0), (sx, sy, height), yaw, faces)
    self.obs.boxes.append((cx, cy, sx / 2, sy / 2, yaw, 0.0, height))

  def tree(self, x, y, height=None):
    rng = self._rng("tree")
    if self._foliage is None:
      self._foliage = tx.foliage(tx.rng_for(self.seed, "foliage"), 1024)
    h = height or rng.uniform(6.0, 11.0)
    r = rng.uniform(0.18, 0.3)
    crown_r = h * rng.uniform(0.25, 0.35)
    crown_z = h - crown_r
    bark = self.b.texture(tx.bark(rng, 128, 32))
    self.b.prism((x, y, 0.0), r, crown_z, 7, bark)
    # Each crown takes its own window of the foliage sheet.
    fs = int(rng.integers(200, 320))
    ox, oy = rng.integers(0, 1024 - fs, 2)
    leaves = self._foliage[oy:oy + fs, ox:ox + fs]
    tint = rng.uniform(0.8, 1.2, 3) * [1.0, rng.uniform(0.9, 1.1), 1.0]
    box = self.b.texture(tx.to_u8(leaves * tint))
    radii = (crown_r * rng.uniform(0.9, 1.1), crown_r * rng.uniform(0.9, 1.1),
             crown_r * rng.uniform(0.8, 1.0))
    self.b.blob(rng, (x, y, crown_z), radii, box, subdiv=2, bumpiness=0.2)
    self.obs.cylinders.append((x, y, r, 0.0, crown_z))
    self.obs.spheres.append((x, y, crown_z, max(radii) * 1.2))

  def board(self, cx, cy, length, yaw, height=0.9, z0=0.0, thickness=0.12):
    """An advertising board: a poster on the front, plain back."""
    rng = self._rng("board")
    ppm = 2 * self.ppm
    front = self.b.texture(tx.poster(rng, int(length * ppm), int(height * ppm)))
    back = self.b.texture(tx.to_u8(tx.plaster(rng, 16, int(length * 8), (80, 80, 85))))
    edge = self.b.texture(np.full((4, 4, 3), 70, np.uint8))
    self.b.box((cx, cy, z0), (length, thickness, height), yaw,
               {"front": front, "back": back, "left": edge, "right": edge,
                "top": edge})
    self.obs.boxes.append((cx, cy, length / 2, thickness / 2, yaw, z0, z0 + height))

  def post(self, x, y, height, radius=0.12, head=None):
    """A lamp post or floodlight mast; head = (sx, sy, sz) lamp housing."""
    rng = self._rng("post")
    metal = tx.to_u8(tx.plaster(rng, 64, 16, tuple(rng.uniform(60, 140, 3))))
    self.b.prism((x, y, 0.0), radius, height, 6, self.b.texture(metal))
    self.obs.cylinders.append((x, y, radius, 0.0, height))
    if head is not None:
      lamp = tx.to_u8(tx.plaster(rng, 32, 32, (215, 215, 200)))
      box = self.b.texture(lamp)
      self.b.box((x, y, height), head, rng.uniform(0, np.pi),
                 {k: box for k in ("front", "back", "left", "right", "top")})
      # The housing turns by a random angle: a square of its full size
      # contains it whatever the angle.
      self.obs.boxes.append((x, y, max(head[:2]), max(head[:2]), 0.0, height,
                             height + head[2]))

  def bench(self, cx, cy, yaw, length=1.8):
    rng = self._rng("bench")
    wood = tx.brick(rng, 32, int(length * 40), tuple(rng.uniform(90, 170, 3)), 60)
    box = self.b.texture(tx.to_u8(wood))
    faces = {k: box for k in ("front", "back", "left", "right", "top")}
    self.b.box((cx, cy, 0.0), (length, 0.5, 0.45), yaw, faces)
    c, s = np.cos(yaw), np.sin(yaw)
    self.b.box((cx - 0.22 * -s, cy - 0.22 * c, 0.45), (length, 0.06, 0.45), yaw,
               faces)
    self.obs.boxes.append((cx, cy, length / 2, 0.3, yaw, 0.0, 0.9))

  def kiosk(self, cx, cy, sx, sy, height, yaw=0.0):
    """A small pavilion whose walls are all posters and signs."""
    rng = self._rng("kiosk")
    faces = {}
    for side in ("front", "back", "left", "right"):
      w = sx if side in ("front", "back") else sy
      faces[side] = self.b.texture(tx.poster(rng, int(w * self.ppm * 1.5),
                                             int(height * self.ppm * 1.5)))
    faces["top"] = self.b.texture(tx.to_u8(tx.plaster(rng, 32, 32, (120, 60, 50))))
    self.b.box((cx, cy, 0.0), (sx, sy, height), yaw, faces)
    self.obs.boxes.append((cx, cy, sx / 2, sy / 2, yaw, 0.0, height))


def scatter(rng, n, region, avoid, min_dist, tries=2000):
  """Up to n points in region (x0, y0, x1, y1), each at least min_dist from
  the others and outside every rectangle in avoid (x0, y0, x1, y1)."""
  pts = []
  x0, y0, x1, y1 = region
  for _ in range(tries):
    if len(pts) >= n:
      break
    p = rng.uniform([x0, y0], [x1, y1])
    if any(a[0] <= p[0] <= a[2] and a[1] <= p[1] <= a[3] for a in avoid):
      continue
    if pts and np.min(np.linalg.norm(np.asarray(pts) - p, axis=1)) < min_dist:
      continue
    pts.append(p)
  return pts
