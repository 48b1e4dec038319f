"""Sky boxes and lighting variants applied to a flat render (docs/synthesis.md).

The dense model is textured with the real frames, so it already carries the
capture's lighting; a variant re-lights it in image space (gain, white
balance, contrast, saturation, and depth haze toward the sky colour, which
is what distance does outdoors) and fills the pixels with no geometry from a
sky box looked up by each pixel's world ray. Cheap enough (~1-2 ms at 224 px)
to keep rendering at tens of images per second.

Variants are named so an experiment can train with or without them:
  plain     clear gradient sky, the model's own colours
  noon      clear sky, brighter, more contrast, neutral-warm
  dusk      orange-violet gradient sky, darker, warm, hazy
  overcast  grey gradient sky, desaturated, flat, hazy
  clouds    textured cloud sky, noon light
  storm     textured dark cloud sky, dim and cold
  jitter    a random sky and a random photometric change per photo
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from posejax.camera import Pinhole


@dataclasses.dataclass(frozen=True)
class Sky:
  zenith: tuple
  horizon: tuple
  ground: tuple
  clouds: float = 0.0          # cloud cover 0..1 (textured skies)
  cloud_rgb: tuple = (255, 255, 255)


SKIES = {
    "clear": Sky((60, 110, 200), (180, 210, 240), (120, 115, 105)),
    "dusk": Sky((50, 40, 110), (250, 150, 80), (70, 55, 50)),
    "overcast": Sky((150, 155, 165), (200, 202, 205), (110, 110, 105)),
    "clouds": Sky((70, 120, 205), (185, 210, 240), (120, 115, 105),
                  clouds=0.55),
    "storm": Sky((55, 60, 70), (120, 125, 135), (70, 70, 65), clouds=0.8,
                 cloud_rgb=(150, 152, 160)),
}


@dataclasses.dataclass(frozen=True)
class Light:
  sky: str
  gain: float = 1.0
  tint: tuple = (1.0, 1.0, 1.0)
  contrast: float = 1.0
  saturation: float = 1.0
  haze_m: float = 0.0         # depth (m) at which haze reaches 63 %; 0: none


VARIANTS = {
    "plain": Light("clear"),
    "noon": Light("clear", gain=1.1, tint=(1.03, 1.0, 0.95), contrast=1.12,
                  saturation=1.1),
    "dusk": Light("dusk", gain=0.7, tint=(1.15, 0.88, 0.7), contrast=0.95,
                  saturation=0.9, haze_m=120.0),
    "overcast": Light("overcast", gain=0.9, tint=(0.96, 0.98, 1.04),
                      contrast=0.8, saturation=0.55, haze_m=80.0),
    "clouds": Light("clouds", gain=1.05, contrast=1.05),
    "storm": Light("storm", gain=0.6, tint=(0.9, 0.95, 1.05), contrast=0.85,
                   saturation=0.6, haze_m=60.0),
}
ALL = tuple(VARIANTS) + ("jitter",)


class ShaderError(ValueError):
  """An unknown variant or sky name."""


def check(names) -> list[str]:
  names = list(names)
  bad = [n for n in names if n not in ALL]
  if bad or not names:
    raise ShaderError(f"unknown variant(s) {bad or names}; choose from "
                      f"{', '.join(ALL)}")
  return names


@functools.lru_cache(maxsize=8)
def _cloud_texture(seed: int, height: int = 128, width: int = 512):
  """Tileable fBm noise in [0, 1], equirectangular (rows: elevation 0..90)."""
  rng = np.random.default_rng(seed)
  out = np.zeros((height, width))
  for octave in range(5):
    h, w = 4 * 2 ** octave, 16 * 2 ** octave
    coarse = rng.random((h, w))
    # Periodic in azimuth: wrap one column before bilinear upsampling.
    coarse = np.concatenate([coarse, coarse[:, :1]], 1)
    yi = np.linspace(0, h - 1, height)
    xi = np.linspace(0, w, width, endpoint=False)
    y0, x0 = np.floor(yi).astype(int), np.floor(xi).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), x0 + 1
    fy, fx = (yi - y0)[:, None], (xi - x0)[None]
    up = (coarse[np.ix_(y0, x0)] * (1 - fy) * (1 - fx)
          + coarse[np.ix_(y1, x0)] * fy * (1 - fx)
          + coarse[np.ix_(y0, x1)] * (1 - fy) * fx
          + coarse[np.ix_(y1, x1)] * fy * fx)
    out += up * 0.5 ** octave
  out -= out.min()
  return out / out.max()


@functools.lru_cache(maxsize=4)
def _camera_rays(cam: Pinhole) -> np.ndarray:
  v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
  rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                   np.ones_like(u)], -1)
  rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
  return rays.reshape(-1, 3).astype(np.float32)


_LUT = 256  # elevation steps of the gradient lookup table


@functools.lru_cache(maxsize=16)
def _gradient_lut(sky_name: str) -> np.ndarray:
  """[2 * _LUT + 1, 3] colours for sin(elevation) from -1 to 1."""
  sky = SKIES[sky_name]
  s = np.linspace(-1.0, 1.0, 2 * _LUT + 1)
  elev = np.arcsin(s)
  t = np.clip(elev / (np.pi / 2), 0, 1)[:, None] ** 0.6
  col = (1 - t) * np.asarray(sky.horizon, float) + t * np.asarray(sky.zenith,
                                                                   float)
  g = np.clip(-elev / 0.3, 0, 1)[:, None]
  ground = (1 - g) * np.asarray(sky.horizon) + g * np.asarray(sky.ground)
  col = np.where((elev < 0)[:, None], ground, col)
  return col.astype(np.float32)


@functools.lru_cache(maxsize=32)
def _panorama(sky_name: str, seed: int) -> np.ndarray:
  """[2 * _LUT + 1, W, 3] sky colours: rows by sin(elevation), columns by
  azimuth (one column when the sky has no clouds)."""
  sky = SKIES[sky_name]
  col = _gradient_lut(sky_name)[:, None]  # [R, 1, 3]
  if sky.clouds <= 0:
    return col
  # A stable per-sky seed (str hash() changes with every process).
  tex = _cloud_texture(seed + 1000 * sorted(SKIES).index(sky_name))
  th, tw = tex.shape
  up = np.linspace(-1.0, 1.0, 2 * _LUT + 1)
  t = np.clip(up, 0, 1) ** 0.6  # ~ elevation / 90 deg, as the gradient
  rows = np.clip((t * (th - 1)).astype(int), 0, th - 1)
  cover = np.clip((tex[rows] - (1 - sky.clouds)) * 4.0, 0, 1)  # [R, tw]
  cover *= np.clip(up * 20.0, 0, 1)[:, None]  # clouds fade at the horizon
  cover = cover[..., None]
  pano = (1 - cover) * col + cover * np.asarray(sky.cloud_rgb, float)
  return pano.astype(np.float32)


def sky_image(sky_name: str, cam: Pinhole, r_wc, seed: int = 0) -> np.ndarray:
  """The sky box seen by camera (cam, R_WC): [H, W, 3] float32.

  Only the world ray's elevation and azimuth matter, so the sky is one
  look-up per pixel in a cached panorama.
  """
  pano = _panorama(sky_name, seed)
  r_wc = np.asarray(r_wc, np.float32)
  rays = _camera_rays(cam)
  up = rays @ r_wc[2]  # world z of each ray = sin(elevation)
  row = np.clip(((up + 1.0) * _LUT).astype(np.int32), 0, 2 * _LUT)
  if pano.shape[1] == 1:
    col = pano[row, 0]
  else:
    tw = pano.shape[1]
    az = np.arctan2(rays @ r_wc[1], rays @ r_wc[0])
    col = pano[row, ((az * (1 / (2 * np.pi)) + 0.5) * tw).astype(np.int32)
               % tw]
  return col.reshape(cam.height, cam.width, 3)


def sky_colors(sky_name: str, cam: Pinhole, r_wc, mask: np.ndarray,
               seed: int = 0) -> np.ndarray:
  """Sky colours [K, 3] for the K pixels where mask is true."""
  return sky_image(sky_name, cam, r_wc, seed)[mask]


_GREY = np.asarray([0.299, 0.587, 0.114], np.float32)


def colour_transform(light: Light) -> tuple[np.ndarray, np.ndarray]:
  """(M [3, 3], b [3]) with relit = rgb @ M + b.

  Gain, tint, saturation and contrast are all affine in the colour, so they
  fold into one matrix: one small matmul per photo instead of four passes.
  """
  m = np.diag(light.gain * np.asarray(light.tint, np.float32))
  sat = (1 - light.saturation) * np.outer(np.ones(3), _GREY).T
  m = m @ (sat + light.saturation * np.eye(3))
  m = m * light.contrast
  b = np.full(3, 128.0 * (1 - light.contrast))
  return m.astype(np.float32), b.astype(np.float32)


def _relight(rgb: np.ndarray, depth: np.ndarray, light: Light,
             sky_rgb: np.ndarray, unit: float) -> np.ndarray:
  m, b = colour_transform(light)
  x = rgb.reshape(-1, 3).astype(np.float32) @ m + b
  x = x.reshape(rgb.shape)
  if light.haze_m > 0:
    a = 1.0 - np.exp(-depth * (1.0 / (light.haze_m * unit)))
    a = a.astype(np.float32)[..., None]
    x = (1 - a) * x + a * sky_rgb
  return x


def random_light(rng: np.random.Generator) -> Light:
  """A random sky and photometric change (the `jitter` variant)."""
  return Light(sky=str(rng.choice(sorted(SKIES))),
               gain=float(rng.uniform(0.6, 1.3)),
               tint=tuple(rng.uniform(0.85, 1.15, 3)),
               contrast=float(rng.uniform(0.75, 1.25)),
               saturation=float(rng.uniform(0.5, 1.3)),
               haze_m=float(rng.choice([0.0, rng.uniform(40, 200)])))


def shade(variant: str, rgb: np.ndarray, depth: np.ndarray, cam: Pinhole,
          r_wc, rng: np.random.Generator, unit: float = 1.0) -> np.ndarray:
  """A flat render (rgb uint8, depth 0 = empty) -> the variant's photo."""
  if variant == "jitter":
    light = random_light(rng)
  elif variant in VARIANTS:
    light = VARIANTS[variant]
  else:
    raise ShaderError(f"unknown variant {variant!r}; choose from "
                      f"{', '.join(ALL)}")
  empty = depth <= 0
  # The haze colour is the sky at the horizon behind each pixel.
  horizon = np.asarray(SKIES[light.sky].horizon, np.float32)
  out = _relight(rgb, depth, light, horizon, unit)
  if empty.any():
    # A few cloud layouts, so their panoramas stay cached.
    seed = int(rng.integers(0, 8)) if variant == "jitter" else 0
    out = np.where(empty[..., None], sky_image(light.sky, cam, r_wc, seed),
                   out)
  return np.clip(out + 0.5, 0, 255).astype(np.uint8)
