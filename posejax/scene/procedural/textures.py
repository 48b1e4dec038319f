"""Procedural textures: every image is drawn from a seeded generator, no files.

SfM matches SIFT features between frames, so the textures are built for it:
detail at several scales (fbm noise, stains, speckle) and no two instances
alike — a facade's windows, a board's poster, a patch of ground all draw
their own random variation, because a periodic pattern (identical windows)
makes features match the wrong instance.
"""

from __future__ import annotations

import zlib

import numpy as np
from PIL import Image, ImageDraw, ImageFont

_GLYPHS = "ABCDEFGHJKLMNPRSTUVWXYZ0123456789"
_WORDS = ("CAFE", "SPORT", "CLUB", "BANK", "HOTEL", "BAR", "PARK", "ARENA",
          "SHOP", "BOOKS", "PIZZA", "METRO", "CITY", "FRESH", "PHARMA", "BAKERY",
          "GYM", "MARKET", "EXIT", "TICKETS", "POST", "RADIO", "TECH", "NOVA")


def rng_for(seed: int, *keys: str) -> np.random.Generator:
  """An independent generator per (seed, part) so adding a part to a scene
  does not reshuffle the randomness of every other part."""
  return np.random.default_rng([int(seed) & 0xFFFFFFFF] +
                               [zlib.crc32(k.encode()) for k in keys])


def _resize(a: np.ndarray, h: int, w: int) -> np.ndarray:
  return np.asarray(Image.fromarray(a.astype(np.float32), mode="F").resize(
      (w, h), Image.Resampling.BICUBIC))


def fbm(rng, h: int, w: int, cells=(256, 64, 16, 4), gains=(1, .5, .3, .2)):
  """Multi-octave value noise [h, w] in roughly [-1, 1]; `cells` are the
  octaves' feature sizes in pixels."""
  out = np.zeros((h, w), np.float32)
  for cell, gain in zip(cells, gains):
    gh, gw = max(2, h // cell + 2), max(2, w // cell + 2)
    out += gain * _resize(rng.uniform(-1, 1, (gh, gw)), h, w)
  return out / sum(gains)


def shade(base, noise, amount) -> np.ndarray:
  """Base colour [3] (0-255) modulated by noise [h, w] -> float [h, w, 3]."""
  return np.asarray(base, np.float32) * (1 + amount * noise[..., None])


def to_u8(img) -> np.ndarray:
  return np.clip(img, 0, 255).astype(np.uint8)


def stains(rng, img: np.ndarray, count: int, size_px: tuple[float, float],
           strength: float = 0.25) -> np.ndarray:
  """Darkens (or lightens) random soft blobs, in place; returns img."""
  h, w = img.shape[:2]
  for _ in range(count):
    r = rng.uniform(*size_px)
    cy, cx = rng.uniform(0, h), rng.uniform(0, w)
    y0, y1 = int(max(0, cy - 2 * r)), int(min(h, cy + 2 * r + 1))
    x0, x1 = int(max(0, cx - 2 * r)), int(min(w, cx + 2 * r + 1))
    if y1 <= y0 or x1 <= x0:
      continue
    yy, xx = np.mgrid[y0:y1, x0:x1]
    ang = rng.uniform(0, np.pi)
    ax, ay = r, r * rng.uniform(0.4, 1.0)
    dx, dy = xx - cx, yy - cy
    u = (dx * np.cos(ang) + dy * np.sin(ang)) / ax
    v = (-dx * np.sin(ang) + dy * np.cos(ang)) / ay
    m = np.clip(1.2 - np.sqrt(u * u + v * v), 0, 1)[..., None]
    s = strength * rng.uniform(0.4, 1.0) * (1 if rng.random() < 0.8 else -0.7)
    img[y0:y1, x0:x1] *= 1 - s * m
  return img


def speckle(rng, img: np.ndarray, amount: float = 12.0) -> np.ndarray:
  img += rng.normal(0, amount, img.shape[:2])[..., None].astype(np.float32)
  return img


def font(size_px: int):
  return ImageFont.load_default(size=max(6, int(size_px)))


def random_text(rng, n_min=3, n_max=8) -> str:
  if rng.random() < 0.5:
    return str(rng.choice(_WORDS))
  n = int(rng.integers(n_min, n_max + 1))
  return "".join(rng.choice(list(_GLYPHS), n))


def _color(rng, sat=(0.4, 1.0), val=(0.4, 1.0)) -> tuple[int, int, int]:
  h, s, v = rng.random(), rng.uniform(*sat), rng.uniform(*val)
  i = int(h * 6) % 6
  f = h * 6 - int(h * 6)
  p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
  rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
  return tuple(int(255 * c) for c in rgb)


def poster(rng, w: int, h: int) -> np.ndarray:
  """An advertising board / poster / shop sign: colour blocks, shapes and
  random glyph text, different for every call."""
  bg = _color(rng, val=(0.5, 1.0))
  img = Image.new("RGB", (w, h), bg)
  d = ImageDraw.Draw(img)
  for _ in range(int(rng.integers(1, 5))):  # shapes
    x0, y0 = rng.uniform(-0.2, 0.9) * w, rng.uniform(-0.2, 0.9) * h
    x1, y1 = x0 + rng.uniform(0.1, 0.6) * w, y0 + rng.uniform(0.2, 0.9) * h
    kind = rng.integers(3)
    c = _color(rng)
    if kind == 0:
      d.rectangle([x0, y0, x1, y1], fill=c)
    elif kind == 1:
      d.ellipse([x0, y0, x1, y1], fill=c)
    else:
      d.polygon([(x0, y1), ((x0 + x1) / 2, y0), (x1, y1)], fill=c)
  for _ in range(int(rng.integers(1, 4))):  # text lines
    size = rng.uniform(0.18, 0.55) * h
    txt = random_text(rng)
    x, y = rng.uniform(0, 0.6) * w, rng.uniform(0, 0.8) * h - size / 4
    tc = _color(rng, val=(0.0, 1.0))
    d.text((x, y), txt, fill=tc, font=font(size))
  a = np.asarray(img, np.float32)
  a = shade(1.0, fbm(rng, h, w, cells=(max(h, 8), 8), gains=(1, .4)), 0.12) * a
  return to_u8(speckle(rng, a, 5))


def brick(rng, h: int, w: int, base, px_per_m: float) -> np.ndarray:
  """Running-bond brick wall with per-brick colour variation."""
  bh = max(2, int(round(0.075 * px_per_m)))
  bw = max(4, int(round(0.24 * px_per_m)))
  rows = h // bh + 2
  cols = w // bw + 2
  per = rng.normal(0, 0.12, (rows, cols, 3)).astype(np.float32)
  yy = np.arange(h) // bh
  offs = (yy % 2) * (bw // 2)
  xx = (np.arange(w)[None, :] + offs[:, None]) // bw
  img = np.asarray(base, np.float32) * (1 + per[yy[:, None], xx])
  mortar_y = (np.arange(h) % bh) == 0
  mortar_x = ((np.arange(w)[None, :] + offs[:, None]) % bw) == 0
  mortar = mortar_y[:, None] | mortar_x
  img[mortar] = img[mortar] * 0.35 + np.float32(170) * 0.65
  img *= 1 + 0.2 * fbm(rng, h, w, cells=(200, 40), gains=(1, .5))[..., None]
  return img


def plaster(rng, h: int, w: int, base) -> np.ndarray:
  n = fbm(rng, h, w, cells=(300, 60, 12, 3), gains=(1, .6, .4, .3))
  return speckle(rng, shade(base, n, 0.18), 6)


def panels(rng, h: int, w: int, base, px_per_m: float) -> np.ndarray:
  """Concrete cladding panels, each with its own tone and bolt marks."""
  img = plaster(rng, h, w, base)
  pw, ph = int(rng.uniform(1.2, 2.5) * px_per_m), int(rng.uniform(0.8, 1.5) * px_per_m)
  for y in range(0, h, ph):
    for x in range(0, w, pw):
      img[y:y + ph, x:x + pw] *= rng.uniform(0.88, 1.12)
      img[y:y + 1, x:x + pw] *= 0.6
      img[y:y + ph, x:x + 1] *= 0.6
  return img


def _window(rng, d: ImageDraw.ImageDraw, box, frame_rgb) -> None:
  """One window, its glass, curtains, blinds and sill drawn uniquely."""
  x0, y0, x1, y1 = box
  w, h = x1 - x0, y1 - y0
  d.rectangle(box, fill=frame_rgb)
  f = max(1, int(0.07 * min(w, h)))
  gx0, gy0, gx1, gy1 = x0 + f, y0 + f, x1 - f, y1 - f
  lit = rng.random() < 0.12
  if lit:
    glass = _color(rng, sat=(0.1, 0.5), val=(0.75, 1.0))
  else:
    v = rng.uniform(0.08, 0.45)
    glass = (int(255 * v * rng.uniform(0.7, 1.0)), int(255 * v * rng.uniform(0.8, 1.1)),
             int(min(255, 255 * v * rng.uniform(1.0, 1.5))))
  d.rectangle([gx0, gy0, gx1, gy1], fill=glass)
  # Sky reflection: a random diagonal bright band.
  if rng.random() < 0.6:
    t = rng.uniform(0, 1)
    bw = rng.uniform(0.1, 0.4) * w
    xa = gx0 + t * w
    refl = tuple(min(255, c + int(rng.uniform(30, 90))) for c in glass)
    d.polygon([(xa, gy0), (xa + bw, gy0), (xa + bw - 0.5 * w, gy1),
               (xa - 0.5 * w, gy1)], fill=refl)
  kind = rng.random()
  if kind < 0.35:  # curtains
    cc = _color(rng, sat=(0.1, 0.8), val=(0.4, 0.95))
    cl = rng.uniform(0.05, 0.5) * (gx1 - gx0)
    cr = rng.uniform(0.05, 0.5) * (gx1 - gx0)
    d.rectangle([gx0, gy0, gx0 + cl, gy1], fill=cc)
    d.rectangle([gx1 - cr, gy0, gx1, gy1], fill=cc)
  elif kind < 0.6:  # blinds pulled down part way
    bc = _color(rng, sat=(0.0, 0.3), val=(0.6, 0.95))
    down = gy0 + rng.uniform(0.1, 0.95) * (gy1 - gy0)
    d.rectangle([gx0, gy0, gx1, down], fill=bc)
    step = max(2, int(0.06 * h))
    for yy in range(int(gy0), int(down), step):
      d.line([gx0, yy, gx1, yy], fill=tuple(int(c * 0.8) for c in bc))
  elif kind < 0.7:  # a plant or object on the sill
    pc = _color(rng, sat=(0.5, 1.0), val=(0.2, 0.6))
    px = gx0 + rng.uniform(0.1, 0.7) * (gx1 - gx0)
    d.ellipse([px, gy1 - 0.35 * h, px + 0.3 * w, gy1], fill=pc)
  # Mullion: some windows are split.
  if rng.random() < 0.6:
    mx = gx0 + rng.uniform(0.35, 0.65) * (gx1 - gx0)
    d.line([mx, gy0, mx, gy1], fill=frame_rgb, width=f)
  if rng.random() < 0.4:
    my = gy0 + rng.uniform(0.2, 0.4) * (gy1 - gy0)
    d.line([gx0, my, gx1, my], fill=frame_rgb, width=f)
  d.rectangle([x0 - f, y1, x1 + f, y1 + 2 * f], fill=(200, 200, 195))  # sill


def facade(rng, width_m: float, height_m: float, px_per_m: float,
           style: dict, ground_floor: bool = True) -> np.ndarray:
  """One building face: wall material, windows per floor (each unique),
  doors, shop signs and posters at street level, grime streaks."""
  w, h = max(8, int(width_m * px_per_m)), max(8, int(height_m * px_per_m))
  kind = style["wall"]
  if kind == "brick":
    img = brick(rng, h, w, style["color"], px_per_m)
  elif kind == "panels":
    img = panels(rng, h, w, style["color"], px_per_m)
  else:
    img = plaster(rng, h, w, style["color"])
  # Grime: darker towards the ground, rain streaks from the top.
  ramp = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
  img *= 1 - 0.18 * ramp ** 3
  streak = fbm(rng, 4, w, cells=(6, 2), gains=(1, .5))[0]
  img *= 1 - 0.1 * np.clip(streak, 0, 1)[None, :, None] * (1 - ramp)
  stains(rng, img, int(width_m * height_m / 25) + 2,
         (0.3 * px_per_m, 2 * px_per_m), 0.2)
  pil = Image.fromarray(to_u8(img))
  d = ImageDraw.Draw(pil)
  floor_h = style["floor_h"] * px_per_m
  n_floors = max(1, int(height_m / style["floor_h"]))
  spacing = style["win_spacing"] * px_per_m
  ww, wh = style["win_w"] * px_per_m, style["win_h"] * px_per_m
  n_cols = max(1, int((w - 0.6 * spacing) / spacing))
  margin = (w - n_cols * spacing) / 2
  frame = tuple(style["frame"])
  start = 1 if ground_floor else 0
  for fl in range(start, n_floors):
    ybot = h - fl * floor_h
    y0 = ybot - floor_h + 0.3 * floor_h
    for c in range(n_cols):
      if rng.random() < 0.04:  # a bricked-up or missing window breaks rhythm
        continue
      xc = margin + (c + 0.5) * spacing + rng.normal(0, 0.01 * spacing)
      jw = ww * rng.uniform(0.97, 1.03)
      frame_i = tuple(int(np.clip(v + rng.normal(0, 8), 0, 255)) for v in frame)
      _window(rng, d, (xc - jw / 2, y0, xc + jw / 2, y0 + wh), frame_i)
    # A string course between floors.
    d.line([0, ybot - floor_h, w, ybot - floor_h],
           fill=tuple(int(v * 0.8) for v in style["color"]),
           width=max(1, int(0.08 * px_per_m)))
  if ground_floor:
    x = rng.uniform(0.5, 2.0) * px_per_m
    while x < w - 2 * px_per_m:
      unit = rng.uniform(2.5, 6.0) * px_per_m
      kind = rng.random()
      gy = h - 0.02 * px_per_m
      if kind < 0.35:  # shop front with a sign
        sw = min(unit, w - x - px_per_m)
        d.rectangle([x, gy - 2.4 * px_per_m, x + sw, gy],
                    fill=tuple(int(v) for v in _color(rng, val=(0.1, 0.4))))
        sign = poster(rng, max(8, int(sw)), max(6, int(0.6 * px_per_m)))
        pil.paste(Image.fromarray(sign), (int(x), int(gy - 3.1 * px_per_m)))
        _window(rng, d, (x + 0.1 * sw, gy - 2.2 * px_per_m, x + 0.9 * sw,
                         gy - 0.3 * px_per_m), frame)
      elif kind < 0.6:  # door
        dw = 1.1 * px_per_m
        d.rectangle([x, gy - 2.2 * px_per_m, x + dw, gy],
                    fill=_color(rng, sat=(0.2, 0.9), val=(0.2, 0.7)))
        d.rectangle([x + 0.15 * dw, gy - 2.0 * px_per_m, x + 0.85 * dw,
                     gy - 1.2 * px_per_m], fill=(60, 70, 85))
        d.text((x, gy - 2.7 * px_per_m), str(int(rng.integers(1, 200))),
               fill=(240, 240, 240), font=font(0.4 * px_per_m))
      elif kind < 0.8:  # poster or graffiti
        pw, ph = rng.uniform(0.6, 1.6) * px_per_m, rng.uniform(0.8, 1.8) * px_per_m
        pil.paste(Image.fromarray(poster(rng, int(pw), int(ph))),
                  (int(x), int(gy - ph - 0.3 * px_per_m)))
      else:  # ground-floor window
        _window(rng, d, (x, gy - 2.3 * px_per_m, x + 1.6 * px_per_m,
                         gy - 0.8 * px_per_m), frame)
      x += unit
  # Drainpipes.
  for _ in range(int(rng.integers(0, 3))):
    px = rng.uniform(0, w)
    d.line([px, 0, px, h], fill=(90, 90, 95), width=max(1, int(0.1 * px_per_m)))
  out = np.asarray(pil, np.float32)
  return to_u8(speckle(rng, out, 4))


def foliage(rng, size: int) -> np.ndarray:
  """Tree crown texture: thousands of random leaf blobs over dark shade."""
  n = fbm(rng, size, size, cells=(128, 32, 8), gains=(1, .6, .4))
  img = shade((50, 85, 40), n, 0.5)
  pil = Image.fromarray(to_u8(img))
  d = ImageDraw.Draw(pil)
  n = size * size // 40
  xy = rng.uniform(0, size, (n, 2))
  r = rng.uniform(1.0, 3.5, n)
  g = rng.uniform(0.5, 1.3, (n, 1))
  cols = np.clip(g * [60, 110, 40] + rng.normal(0, [15, 20, 10], (n, 3)), 0, 255)
  for (x, y), rr, c in zip(xy.tolist(), r.tolist(), cols.astype(int).tolist()):
    d.ellipse([x - rr, y - rr * 0.6, x + rr, y + rr * 0.6], fill=tuple(c))
  return to_u8(speckle(rng, np.asarray(pil, np.float32), 8))


def bark(rng, h: int, w: int) -> np.ndarray:
  n = fbm(rng, h, w, cells=(64, 8, 2), gains=(1, .8, .5))
  streaks = _resize(rng.uniform(-1, 1, (4, w // 2 + 2)), h, w)
  return to_u8(speckle(rng, shade((95, 75, 55), 0.6 * n + 0.5 * streaks, 0.5), 8))


def seats(rng, h: int, w: int, px_per_m: float, base) -> np.ndarray:
  """A stand's step riser with a row of plastic seats, colours varying and
  some seats missing, plus painted row numbers."""
  img = plaster(rng, h, w, (150, 150, 148))
  pil = Image.fromarray(to_u8(img))
  d = ImageDraw.Draw(pil)
  sw = 0.5 * px_per_m
  x = rng.uniform(0, sw)
  while x < w - sw:
    if rng.random() > 0.05:
      c = tuple(int(np.clip(v + rng.normal(0, 18), 0, 255)) for v in base)
      if rng.random() < 0.08:
        c = _color(rng)
      d.rectangle([x + 0.05 * sw, 0.1 * h, x + 0.9 * sw, 0.85 * h], fill=c)
      d.rectangle([x + 0.05 * sw, 0.75 * h, x + 0.9 * sw, 0.85 * h],
                  fill=tuple(int(v * 0.6) for v in c))
    if rng.random() < 0.04:
      d.text((x, 0.1 * h), str(int(rng.integers(1, 99))), fill=(255, 255, 255),
             font=font(0.5 * h))
    x += sw
  return to_u8(np.asarray(pil, np.float32))


def sky(rng, kind: dict, w: int = 2048, h: int = 512) -> np.ndarray:
  """Equirectangular sky dome texture (rows: zenith at the top, the nadir at
  the bottom): a zenith-to-horizon gradient, clouds, a faint skyline of
  distant hills and buildings at the horizon, and hazy ground below."""
  v = np.linspace(0, 1, h, dtype=np.float32)[:, None]  # 0 zenith, 1 nadir
  elev = (0.5 - v) * np.pi  # elevation angle
  zen, hor, ground = (np.asarray(kind[k], np.float32) for k in
                      ("zenith", "horizon", "ground"))
  t = np.clip(elev / (np.pi / 2), 0, 1) ** 0.5
  img = hor * (1 - t[..., None]) + zen * t[..., None]
  img = np.broadcast_to(img, (h, w, 3)).copy()
  clouds = fbm(rng, h, w, cells=(256, 64, 16), gains=(1, .5, .25))
  cover = kind["clouds"]
  c = np.clip((clouds + 0.6 * cover - 0.3) * 2.5, 0, 1) * (elev > 0.02)
  cloud_rgb = np.asarray(kind["cloud"], np.float32)
  img = img * (1 - c[..., None]) + cloud_rgb * c[..., None]
  # Distant skyline just above the horizon (also a rotation cue).
  hz = h // 2
  sil = np.zeros(w, np.float32)
  x = 0
  while x < w:
    bw = int(rng.uniform(0.004, 0.02) * w)
    sil[x:x + bw] = rng.uniform(0.0, 0.035) * h if rng.random() < 0.7 else 0
    x += bw
  hills = (0.5 + 0.5 * _resize(rng.uniform(-1, 1, (2, 12)), 2, w)[0]) * 0.03 * h
  sil = np.maximum(sil, hills)
  rows = np.arange(h)[:, None]
  mask = (rows < hz) & (rows >= hz - sil[None, :])
  far = np.asarray(kind["far"], np.float32)
  img[mask] = far * (1 + 0.1 * rng.normal(0, 1, (mask.sum(), 1)))
  below = rows[:, 0] >= hz
  grain = fbm(rng, int(below.sum()), w, cells=(64, 8))
  img[below] = ground * (1 + 0.08 * grain[..., None])
  return to_u8(img)
