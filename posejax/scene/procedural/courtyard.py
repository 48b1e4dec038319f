"""`courtyard`: a paved square closed on all sides by building facades.

Like the paper's law-school scene: about 44 m x 34 m of open paving with a
fountain, planted trees, benches, a kiosk and lamp posts, enclosed by ten
buildings of different heights and styles. Distinct from the stadium
(enclosed, nearer walls, stone paving) for the transfer experiment. Origin
at the square's centre, z up, metres.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from posejax.scene.procedural import place as pl
from posejax.scene.procedural import shapes
from posejax.scene.procedural import textures as tx

HALF = (22.0, 17.0)   # open square half extents
DEPTH = 10.0          # building depth
EXTENT = (-34.0, -29.0, 34.0, 29.0)
GROUND_PPM = 40.0     # 2.5 cm texels

# Walking loops per capture preset (static: a walk needs no textures).
LOOPS = {
    "tiny": pl.Loop((0.0, -8.5), (3.5, 1.2), (0.0, 14.0)),
    "demo": pl.Loop((0.0, 0.0), (13.5, 9.0), (0.0, 0.0), pitch_deg=6.0),
    "paper": pl.Loop((0.0, 0.0), (14.0, 9.5), (0.0, 0.0), laps=7, pitch_deg=6.0),
}

# Orbits round the fountain (basin radius 3.2 m, column to 3 m), above the
# benches: an object-centred capture looking down 30-60 deg.
ORBITS = {
    "tiny": pl.Orbit((0.0, 0.0), 7.0, (3.0, 5.0)),
    "demo": pl.Orbit((0.0, 0.0), 7.0, (3.0, 5.5), laps=2),
    "paper": pl.Orbit((0.0, 0.0), 7.0, (3.0, 6.0), laps=6),
}


def _ground(seed: int) -> np.ndarray:
  rng = tx.rng_for(seed, "courtyard-ground")
  x0, y0, x1, y1 = EXTENT
  w, h = int((x1 - x0) * GROUND_PPM), int((y1 - y0) * GROUND_PPM)
  n = tx.fbm(rng, h, w, cells=(500, 150, 40, 10, 3), gains=(1, .7, .5, .35, .3))
  img = tx.shade((158, 150, 138), n, 0.22)
  # Stone setts of 0.4 x 0.25 m in running bond, each its own tone.
  sw, sh = int(0.4 * GROUND_PPM), int(0.25 * GROUND_PPM)
  rows, cols = h // sh + 2, w // sw + 2
  # Mostly brightness, a little hue: granite setts, not a mosaic.
  tone = rng.normal(1.0, 0.025, (rows, cols, 3)).astype(np.float32)
  tone *= rng.uniform(0.78, 1.2, (rows, cols, 1)).astype(np.float32)
  yy = np.arange(h) // sh
  xx = (np.arange(w)[None, :] + (yy % 2)[:, None] * (sw // 2)) // sw
  img *= tone[yy[:, None], xx]
  joint = ((np.arange(h) % sh) < 1)[:, None] | (
      ((np.arange(w)[None, :] + (yy % 2)[:, None] * (sw // 2)) % sw) < 1)
  img[joint] *= 0.55
  # A contrasting pattern of darker slabs: bands and a ring round the fountain.
  X = x0 + (np.arange(w)[None, :] + 0.5) / GROUND_PPM  # pylint: disable=invalid-name
  Y = y1 - (np.arange(h)[:, None] + 0.5) / GROUND_PPM  # pylint: disable=invalid-name
  r = np.hypot(X, Y)
  band = ((r > 5.0) & (r < 6.2)) | (np.abs(np.abs(X) - 9.0) < 0.5) & (np.abs(Y) < 15)
  img[band] *= np.float32([0.62, 0.6, 0.66])
  tx.stains(rng, img, 700, (0.3 * GROUND_PPM, 2.5 * GROUND_PPM), 0.28)
  tx.speckle(rng, img, 9)
  pil = Image.fromarray(tx.to_u8(img))
  dr = ImageDraw.Draw(pil)
  # Manhole covers, drains and painted marks: unique landmarks on the ground.
  for _ in range(12):
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    rr = rng.uniform(0.3, 0.45) * GROUND_PPM
    dr.ellipse([cx - rr, cy - rr, cx + rr, cy + rr], fill=(70, 68, 66))
    for k in range(-3, 4):
      dr.line([cx - rr * 0.8, cy + k * rr / 4, cx + rr * 0.8, cy + k * rr / 4],
              fill=(95, 92, 88), width=2)
  for _ in range(25):
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    text = tx.random_text(rng, 2, 5)
    paint = (230, 220, 90) if rng.random() < .5 else (235, 235, 235)
    dr.text((cx, cy), text, fill=paint,
            font=tx.font(rng.uniform(0.3, 0.7) * GROUND_PPM))
  return np.asarray(pil)


def build(seed: int = 0) -> pl.Place:
  rng = tx.rng_for(seed, "courtyard-layout")
  obstacles = pl.Obstacles()
  builder = shapes.Builder(shapes.Atlas(4096))
  kit = pl.Kit(seed, builder, obstacles, px_per_m=30.0)
  hx, hy = HALF
  styles = list(pl.STYLES)
  # South and north rows (facing the square), split into unequal buildings.
  for side, y in (("south", -hy - DEPTH / 2), ("north", hy + DEPTH / 2)):
    cuts = np.sort(rng.uniform(-hx + 8, hx - 8, 2))
    edges = [-hx - DEPTH, *cuts, hx + DEPTH]
    for x0, x1 in zip(edges[:-1], edges[1:]):
      style = styles[int(rng.integers(len(styles)))]
      face = "back" if side == "south" else "front"
      kit.building((x0 + x1) / 2, y, x1 - x0, DEPTH, rng.uniform(10, 19),
                   style=style, sides=(face,))
  for side, x in (("west", -hx - DEPTH / 2), ("east", hx + DEPTH / 2)):
    cut = rng.uniform(-hy + 6, hy - 6)
    for y0, y1 in ((-hy, cut), (cut, hy)):
      style = styles[int(rng.integers(len(styles)))]
      face = "right" if side == "west" else "left"
      kit.building(x, (y0 + y1) / 2, DEPTH, y1 - y0, rng.uniform(9, 16),
                   style=style, sides=(face,))
  # Fountain: basin and a column.
  b = kit.b
  stone = tx.plaster(rng, 48, 512, (175, 170, 160))
  stone = b.texture(tx.to_u8(tx.stains(rng, stone, 30, (2, 8))))
  ripples = tx.fbm(rng, 128, 128, cells=(32, 8))
  water = b.texture(tx.to_u8(tx.shade((70, 110, 130), ripples, 0.3)))
  b.prism((0.0, 0.0, 0.0), 3.2, 0.6, 12, stone, top_box=water)
  b.prism((0.0, 0.0, 0.6), 0.5, 2.4, 8, stone, top_box=stone)
  obstacles.cylinders.append((0.0, 0.0, 3.2, 0.0, 0.6))
  obstacles.cylinders.append((0.0, 0.0, 0.5, 0.0, 3.0))
  for x, y in ((-11, -4.5), (11, -4.5), (-11, 4.5), (11, 4.5), (-17, -12),
               (17, 12), (-17, 12), (17, -12)):
    planter = b.texture(tx.poster(rng, 256, 32) if rng.random() < 0.3 else
                        tx.to_u8(tx.plaster(rng, 32, 256, (120, 120, 125))))
    b.prism((x, y, 0.0), 1.2, 0.5, 8, planter)
    kit.tree(x + rng.uniform(-.2, .2), y + rng.uniform(-.2, .2), rng.uniform(5, 7.5))
    obstacles.cylinders.append((x, y, 1.2, 0.0, 0.5))
  kit.kiosk(-8.0, 14.2, 3.0, 2.4, 2.8, yaw=0.1)
  kit.kiosk(7.5, -14.2, 2.6, 2.6, 2.7, yaw=-0.2)
  for x, y, yaw in ((-5, -6, 0.0), (5, 6, np.pi), (-6, 6, np.pi), (6, -6, 0.0),
                    (-19, 10, np.pi / 2), (19, -10, -np.pi / 2)):
    kit.bench(float(x), float(y), yaw)
  for x, y in ((-20, -15), (20, -15), (-20, 15), (20, 15), (0, -15.5), (0, 15.5)):
    kit.post(float(x), float(y), 4.2, radius=0.09, head=(0.45, 0.45, 0.5))
  # Signs and posters on poles at the edges of the square.
  for x, y, yaw in ((-15, -15.8, 0.0), (14, 15.8, np.pi), (-21, 5, -np.pi / 2),
                    (21, -4, np.pi / 2)):
    kit.board(float(x), float(y), rng.uniform(1.8, 3.0), yaw, height=1.4, z0=0.6)
  ground = shapes.ground_part(_ground(seed), *EXTENT)
  return pl.Place("courtyard", seed, [ground, builder.build()], obstacles,
                  EXTENT, (-hx, -hy, hx, hy), LOOPS)
