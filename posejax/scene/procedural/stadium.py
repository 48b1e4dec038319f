"""`stadium`: a school sports ground of about 100 m x 50 m, like the paper's.

A 6-lane running track (50 m straights, 18 m inner radius) round a football
pitch, a main stand with a canopy on the south side and a smaller stand on
the north, advertising boards along the track, floodlight masts, and school
buildings, a gym hall and trees around. World frame: origin at the pitch
centre, x along the straights, z up, metres.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from posejax.scene.procedural import place as pl
from posejax.scene.procedural import shapes
from posejax.scene.procedural import textures as tx

STRAIGHT = 25.0      # half length of the straights
R_IN = 18.0          # inner radius of the track
LANES, LANE_W = 6, 1.22
R_OUT = R_IN + LANES * LANE_W
EXTENT = (-90.0, -66.0, 90.0, 66.0)
GROUND_PPM = 16.0    # ground texels per metre (6.25 cm)

# Walking loops per capture preset (static: a walk needs no textures).
LOOPS = {
    # Short walks hug the main stand; the full preset laps the track.
    "tiny": pl.Loop((0.0, -18.0), (3.5, 1.2), (0.0, 12.0)),
    "demo": pl.Loop((0.0, -17.5), (15.0, 3.0), (0.0, 14.0)),
    "paper": pl.Loop((0.0, 0.0), (STRAIGHT + 15.0, R_OUT - 3.0), (0.0, 0.0),
                     power=3.0, laps=3),
}


def _oval_distance(x, y):
  """Distance from the track's centre line set: |y| on the straights,
  radial distance from the bend centres beyond them."""
  ax = np.abs(x)
  return np.where(ax <= STRAIGHT, np.abs(y), np.hypot(ax - STRAIGHT, y))


def _ground(seed: int) -> np.ndarray:
  rng = tx.rng_for(seed, "stadium-ground")
  x0, y0, x1, y1 = EXTENT
  w, h = int((x1 - x0) * GROUND_PPM), int((y1 - y0) * GROUND_PPM)
  xs = x0 + (np.arange(w) + 0.5) / GROUND_PPM
  ys = y1 - (np.arange(h) + 0.5) / GROUND_PPM  # row 0 is the north edge
  # Broadcast row and column coordinates: full [h, w] grids only where needed.
  X = xs.astype(np.float32)[None, :]  # pylint: disable=invalid-name
  Y = ys.astype(np.float32)[:, None]  # pylint: disable=invalid-name
  d = _oval_distance(X, Y)
  # One base colour and noise amplitude per texel, then one noise multiply:
  # apron slabs, asphalt beyond, rubber track, striped grass.
  base = np.empty((h, w, 3), np.float32)
  amp = np.full((h, w), 0.25, np.float32)
  slab = rng.uniform(0.85, 1.12, (int(y1 - y0) + 2, int(x1 - x0) + 2))
  slab = slab.astype(np.float32)
  base[:] = np.float32([150, 148, 140])
  base *= slab[(y1 - Y).astype(int), (X - x0).astype(int)][..., None]
  joints = ((X - x0) % 1.0 < 0.06) | ((y1 - Y) % 1.0 < 0.06)
  base[joints] *= 0.7
  outer = (np.abs(X) > 58) | (np.abs(Y) > 37)
  base[outer], amp[outer] = (85, 85, 88), 0.35
  track = (d >= R_IN) & (d <= R_OUT)
  base[track], amp[track] = (165, 72, 52), 0.25
  grass = d < R_IN
  stripe_x = np.broadcast_to(X, (h, w))[grass]
  stripes = np.where(((stripe_x + 28) // 5.6).astype(int) % 2 == 0, 1.06, 0.94)
  base[grass] = np.float32([62, 118, 46]) * stripes[:, None].astype(np.float32)
  amp[grass] = 0.35
  del joints, outer, grass, slab, stripe_x
  noise = tx.fbm(rng, h, w, cells=(400, 120, 30), gains=(1, .6, .4))
  noise += 0.7 * tx.fbm(rng, h, w, cells=(8, 2), gains=(1, .7))
  noise *= amp
  noise += 1
  img = base
  img *= noise[..., None]
  del noise
  tx.stains(rng, img, 500, (0.5 * GROUND_PPM, 4 * GROUND_PPM), 0.25)
  tx.speckle(rng, img, 10)
  pil = Image.fromarray(tx.to_u8(img))
  dr = ImageDraw.Draw(pil)

  def px(x, y):
    return ((x - x0) * GROUND_PPM, (y1 - y) * GROUND_PPM)

  def rect(xa, ya, xb, yb, **kw):  # any two corners, in metres
    (u0, v0), (u1, v1) = px(xa, ya), px(xb, yb)
    dr.rectangle([min(u0, u1), min(v0, v1), max(u0, u1), max(v0, v1)], **kw)

  white = (238, 238, 232)
  lw = max(2, int(0.1 * GROUND_PPM))
  # Pitch markings: touch lines, halfway line, centre circle, boxes.
  rect(-28, 17, 28, -17, outline=white, width=lw)
  dr.line([*px(0, 17), *px(0, -17)], fill=white, width=lw)
  dr.ellipse([*px(-6, 6), *px(6, -6)], outline=white, width=lw)
  for sgn in (-1, 1):
    rect(sgn * 28, 10, sgn * 20, -10, outline=white, width=lw)
    rect(sgn * 28, 4.5, sgn * 25, -4.5, outline=white, width=lw)
    dr.ellipse([*px(sgn * 22 - 0.2, 0.2), *px(sgn * 22 + 0.2, -0.2)], fill=white)
  # Sand pit and runway in the west D.
  rect(-41, 3, -36, -3, fill=(200, 180, 130))
  pil_arr = np.asarray(pil).copy()
  lane_lines = np.zeros((h, w), bool)
  for k in range(LANES + 1):
    lane_lines |= np.abs(d - (R_IN + k * LANE_W)) < 0.05
  pil_arr[lane_lines] = white
  pil = Image.fromarray(pil_arr)
  dr = ImageDraw.Draw(pil)
  # Start/finish line and lane numbers.
  for xs_line in (-STRAIGHT + 2, STRAIGHT - 8):
    dr.line([*px(xs_line, -R_IN), *px(xs_line, -R_OUT)], fill=white, width=lw)
  for k in range(LANES):
    yc = -(R_IN + (k + 0.5) * LANE_W)
    xx, yy = px(STRAIGHT - 7, yc + 0.4)
    dr.text((xx, yy), str(k + 1), fill=white, font=tx.font(0.8 * GROUND_PPM))
  # Parking bays in the asphalt, each bay numbered.
  for i, xb in enumerate(np.arange(-80, 80, 2.6)):
    for yb, sgn in ((62, -1), (-62, 1)):
      if abs(xb) < 8:
        continue
      dr.line([*px(xb, yb), *px(xb, yb + sgn * 5)], fill=white, width=lw)
      if rng.random() < 0.5:
        t = px(xb + 0.6, yb + sgn * 1.5)
        dr.text(t, str(i), fill=(220, 210, 120), font=tx.font(0.6 * GROUND_PPM))
  return np.asarray(pil)


def _stand(kit: pl.Kit, y_front: float, x_half: float, steps: int, south: bool,
           canopy: bool):
  """Tiered stand: each riser a row of seats, back wall with sponsor signs."""
  b, rng, ppm = kit.b, tx.rng_for(kit.seed, "stand", str(south)), 40.0
  rise, tread = 0.45, 0.8
  sgn = -1.0 if south else 1.0  # the stand extends away from the track
  yaw = np.pi if south else 0.0  # "front" faces the track
  seat_color = (30, 80, 170) if south else (200, 40, 40)
  length = 2 * x_half
  for i in range(steps):
    yc = y_front + sgn * (i + 0.5) * tread
    riser = b.texture(tx.seats(rng, int(rise * ppm), int(length * ppm), ppm,
                               seat_color))
    top = b.texture(tx.to_u8(tx.stains(rng, tx.plaster(
        rng, int(tread * 20), int(length * 20), (160, 158, 152)), 20, (2, 8))))
    b.box((0.0, yc, i * rise), (length, tread, rise), yaw,
          {"front": riser, "top": top})
  depth = steps * tread
  yc = y_front + sgn * depth / 2
  side = b.texture(tx.facade(rng, depth, steps * rise, 25, pl.STYLES[2],
                             ground_floor=False))
  for xs in (-x_half, x_half):
    b.box((xs, yc, 0.0), (0.3, depth, steps * rise), yaw,
          {"left": side, "right": side})
  wall_h = steps * rise + 2.2
  y_back = y_front + sgn * (depth + 0.15)
  wall_front = b.texture(_sponsor_wall(rng, length, wall_h - steps * rise, 30))
  back = b.texture(tx.facade(rng, length, wall_h, 25, pl.STYLES[0], True))
  b.box((0.0, y_back, steps * rise), (length, 0.3, wall_h - steps * rise), yaw,
        {"front": wall_front})
  b.box((0.0, y_back, 0.0), (length, 0.3, wall_h), yaw, {"back": back})
  kit.obs.boxes.append((0.0, yc, x_half + 0.15, depth / 2 + 0.3, 0.0, 0.0, wall_h))
  if canopy:
    under = b.texture(tx.to_u8(tx.panels(rng, int(depth * 15), int(length * 15),
                                         (200, 200, 205), 15)))
    edge = b.texture(_sponsor_wall(rng, length, 0.8, 30))
    z = wall_h + 2.5
    b.box((0.0, yc, z), (length + 1, depth + 1, 0.8), yaw,
          {"front": edge, "top": under, "back": edge})
    # The underside, seen from the track: a quad facing down.
    c0 = y_front + sgn * -0.5
    c1 = y_front + sgn * (depth + 0.5)
    x0, x1 = -x_half - 0.5, x_half + 0.5
    if south:
      b.quad((x0, c0, z), (x1, c0, z), (x1, c1, z), (x0, c1, z), under)
    else:
      b.quad((x1, c0, z), (x0, c0, z), (x0, c1, z), (x1, c1, z), under)
    for xp in np.linspace(-x_half, x_half, 5):
      kit.post(xp, y_front + sgn * depth, z, radius=0.15)
    kit.obs.boxes.append((0.0, yc, x_half + 0.5, depth / 2 + 0.5, 0.0, z, z + 0.8))


def _sponsor_wall(rng, length, height, ppm):
  w, h = int(length * ppm), max(8, int(height * ppm))
  img = np.zeros((h, w, 3), np.uint8)
  x = 0
  while x < w:
    pw = int(rng.uniform(2.0, 5.0) * ppm)
    img[:, x:x + pw] = tx.poster(rng, pw, h)[:, :max(0, min(pw, w - x))]
    x += pw
  return img


def build(seed: int = 0) -> pl.Place:
  rng = tx.rng_for(seed, "stadium-layout")
  obstacles = pl.Obstacles()
  builder = shapes.Builder(shapes.Atlas(4096))
  kit = pl.Kit(seed, builder, obstacles)
  _stand(kit, -(R_OUT + 2.5), 22.0, 7, south=True, canopy=True)
  _stand(kit, R_OUT + 2.5, 16.0, 5, south=False, canopy=False)
  # Boards along the track's outer edge, straights and bends.
  for sgn in (-1, 1):
    x = -STRAIGHT
    while x < STRAIGHT - 2:
      length = rng.uniform(3.0, 5.0)
      kit.board(x + length / 2, sgn * (R_OUT + 1.0), length, np.pi if sgn < 0 else 0.0)
      x += length + rng.uniform(0.1, 0.6)
    for a in np.linspace(-np.pi / 2 + 0.15, np.pi / 2 - 0.15, 7):
      r = R_OUT + 1.0
      ang = a if sgn > 0 else np.pi - a
      bx = sgn * STRAIGHT + r * np.cos(ang)
      by = r * np.sin(ang)
      # The poster faces the bend centre.
      kit.board(bx, by, 4.0, ang + np.pi / 2 + np.pi)
  # Buildings round the ground: school blocks west, gym east, more behind.
  kit.building(-66.0, 0.0, 12.0, 44.0, 13.0)
  kit.building(67.0, -4.0, 14.0, 32.0, 9.5)
  kit.building(66.0, 27.0, 10.0, 14.0, 7.0)
  kit.building(-35.0, -48.0, 26.0, 10.0, 12.0)
  kit.building(0.0, -50.0, 20.0, 9.0, 9.0)
  kit.building(34.0, -49.0, 24.0, 11.0, 15.0)
  kit.building(-30.0, 48.0, 30.0, 10.0, 10.0)
  kit.building(30.0, 50.0, 22.0, 12.0, 16.0)
  kit.building(-60.0, 44.0, 14.0, 14.0, 18.0)
  kit.building(62.0, -44.0, 16.0, 14.0, 11.0)
  kit.kiosk(46.0, -28.0, 3.0, 2.5, 2.8, yaw=0.3)
  kit.kiosk(-47.0, 29.0, 2.5, 2.5, 2.6, yaw=-0.5)
  for xy in ((-46, -32), (46, 32), (-46, 32), (46, -32)):
    kit.post(xy[0], xy[1], 16.0, radius=0.25, head=(2.4, 0.8, 1.6))
  for x in np.arange(-40, 41, 10):
    kit.post(float(x), -40.0, 4.5, radius=0.08, head=(0.5, 0.3, 0.3))
  for x in (-48, -40, 40, 48):
    kit.bench(float(x), -27.0, 0.0)
    kit.bench(float(x), 27.0, np.pi)
  # Trees in the open ground between the apron and the buildings.
  avoid = [(-60, -37, 60, 37)] + [
      (cx - hx - 3, cy - hy - 3, cx + hx + 3, cy + hy + 3)
      for cx, cy, hx, hy, *_ in obstacles.boxes]
  for p in pl.scatter(rng, 46, (-86, -62, 86, 62), avoid, 6.0):
    kit.tree(float(p[0]), float(p[1]))
  for x in np.arange(-54, 55, 9.0):  # an avenue behind the north stand
    kit.tree(float(x + rng.uniform(-1, 1)), 38.5 + rng.uniform(-0.5, 0.5))
  ground = shapes.ground_part(_ground(seed), *EXTENT)
  return pl.Place("stadium", seed, [ground, builder.build()], obstacles,
                  EXTENT, (-58.0, -36.0, 58.0, 36.0), LOOPS)
