"""What every image goes through before the net: the paper's centre crop,
the optional resize to data.input_size, mean and std, and the training-only
turns and photometric jitter. Training (input_pipeline), inference and the
ONNX graph share these, so a query is prepared as the train photos were.
"""

from __future__ import annotations

import functools

import numpy as np

from posejax import camera


class DataError(ValueError):
  """A missing or unusable data directory, named with the problem."""


def center_crop(images: np.ndarray, crop: int) -> np.ndarray:
  """[..., S, S, 3] -> [..., crop, crop, 3] (the paper's centre crop)."""
  h, w = images.shape[-3], images.shape[-2]
  if crop > min(h, w):
    raise DataError(f"crop {crop} is larger than the shard images ({h}x{w})")
  top, left = (h - crop) // 2, (w - crop) // 2
  return images[..., top:top + crop, left:left + crop, :]


def net_side(config) -> int:
  """The side of the square image the net sees: data.input_size, else the
  crop itself (the paper's)."""
  size = int(config.data.get("input_size", 0))
  if size < 0:
    raise DataError(f"data.input_size={size}: use a side in pixels, or 0 "
                    "for the crop as it is")
  return size or int(config.data.crop)


@functools.lru_cache(maxsize=8)
def resize_weights(src: int, dst: int) -> np.ndarray:
  """[dst, src] rows of a linear (triangle) resample from src to dst pixels,
  its support widened by the scale when shrinking (PIL's antialiased
  BILINEAR), so a smaller side averages what it drops instead of aliasing.
  Each row sums to 1. Cached (read-only): every train image asks for the
  same two."""
  scale = src / dst
  support = max(scale, 1.0)
  centres = (np.arange(dst) + 0.5) * scale
  taps = np.arange(src) + 0.5
  w = np.maximum(0.0, 1.0 - np.abs(taps[None, :] - centres[:, None]) / support)
  w = (w / w.sum(axis=1, keepdims=True)).astype(np.float32)
  w.setflags(write=False)
  return w


def resize_square(images: np.ndarray, side: int, xp=np) -> np.ndarray:
  """[..., S, S, C] -> float32 [..., side, side, C] (resize_weights on both
  axes); the same crop seen with fewer or more pixels, its field of view
  unchanged, so the input's angular resolution is what changes. xp=jnp
  traces it (the ONNX export's graph holds it)."""
  images = xp.asarray(images, xp.float32)
  if images.shape[-3] == side and images.shape[-2] == side:
    return images
  rows = resize_weights(images.shape[-3], side)
  cols = resize_weights(images.shape[-2], side)
  # Two tensordots, one axis each (BLAS): one einsum over both loops over
  # all four pixel indices at once, ~2000x slower at 112 -> 84.
  x = xp.tensordot(images, rows, axes=([-3], [1]))  # [..., W, C, side]
  x = xp.tensordot(x, cols, axes=([-3], [1]))  # [..., C, side, side]
  x = xp.moveaxis(x, -3, -1)
  return np.ascontiguousarray(x) if xp is np else x


def turned_crop(image: np.ndarray, k, turn, crop: int) -> np.ndarray:
  """The centre crop that `image`'s camera (intrinsics k) sees turned by `turn`.

  uint8 [S, S, 3] -> float32 [crop, crop, 3], bilinear. Each crop pixel
  reads the source at camera.turn_homography; the margin the centre crop
  leaves (8 px a side at 128 -> 112, about 3 degrees of pan) holds what the
  turned view brings into frame, and anything beyond it repeats the edge.
  """
  h, w = image.shape[:2]
  top, left = (h - crop) // 2, (w - crop) // 2
  m = camera.turn_homography(k, turn)
  # Pixel centres at integer + 0.5 of the intrinsics' frame (camera.Pinhole).
  u = np.arange(crop, dtype=np.float64)[None, :] + left + 0.5
  v = np.arange(crop, dtype=np.float64)[:, None] + top + 0.5
  den = m[2, 0] * u + m[2, 1] * v + m[2, 2]
  x = (m[0, 0] * u + m[0, 1] * v + m[0, 2]) / den - 0.5
  y = (m[1, 0] * u + m[1, 1] * v + m[1, 2]) / den - 0.5
  x = np.clip(x, 0, w - 1).astype(np.float32)
  y = np.clip(y, 0, h - 1).astype(np.float32)
  x0 = np.minimum(x.astype(np.int32), w - 2)
  y0 = np.minimum(y.astype(np.int32), h - 2)
  fx, fy = (x - x0)[..., None], (y - y0)[..., None]
  # Gathers from the flat image: half the time of 2-D fancy indexing.
  flat = np.asarray(image).reshape(-1, image.shape[-1]).astype(np.float32)
  i = y0 * w + x0
  a, b, c, d = flat[i], flat[i + 1], flat[i + w], flat[i + w + 1]
  upper, lower = a + (b - a) * fx, c + (d - c) * fx
  return upper + (lower - upper) * fy


def normalize(images, mean, std) -> np.ndarray:
  """uint8 crops -> float32 (x - mean) / std."""
  x = np.asarray(images, np.float32) - np.asarray(mean, np.float32)
  return x / np.asarray(std, np.float32)


def photometric(image: np.ndarray, strength: float,
                rng: np.random.Generator) -> np.ndarray:
  """Brightness, contrast and per-channel gain jitter, in 0-255 floats."""
  x = image.astype(np.float32)
  gain = 1.0 + rng.uniform(-strength, strength)
  color = 1.0 + rng.uniform(-strength / 2, strength / 2, size=3)
  mean = x.mean()
  contrast = 1.0 + rng.uniform(-strength, strength)
  x = (x - mean) * contrast + mean
  return np.clip(x * gain * color, 0.0, 255.0)
