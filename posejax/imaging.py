"""The one resize/crop every photo goes through before it is stored in shards.

Real frames and synthesized photos share it, so a photo rendered at a real
frame's label pose lines up with that frame pixel for pixel: the image is
resized so its short side is `size`, then centre-cropped to size x size, and
the intrinsics follow the same map (`square_camera`).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from posejax.geometry import Pinhole


def _square_box(width: int, height: int, size: int):
  scale = size / min(width, height)
  new_w, new_h = max(size, round(width * scale)), max(size, round(height * scale))
  left, top = (new_w - size) // 2, (new_h - size) // 2
  return scale, new_w, new_h, left, top


def square_camera(cam: Pinhole, size: int) -> Pinhole:
  """Intrinsics of `cam` after the short-side resize and centre crop."""
  _, new_w, new_h, left, top = _square_box(cam.width, cam.height, size)
  # Scale x and y separately so rounding the resized size stays exact.
  sx, sy = new_w / cam.width, new_h / cam.height
  scaled = Pinhole(new_w, new_h, cam.fx * sx, cam.fy * sy, cam.cx * sx,
                   cam.cy * sy)
  return scaled.cropped(left, top, size, size)


def square_image(image: np.ndarray, size: int) -> np.ndarray:
  """uint8 [H, W, 3] -> uint8 [size, size, 3] (antialiased resize, crop)."""
  h, w = image.shape[:2]
  _, new_w, new_h, left, top = _square_box(w, h, size)
  pil = Image.fromarray(np.asarray(image, np.uint8))
  if (new_w, new_h) != (w, h):
    pil = pil.resize((new_w, new_h), Image.Resampling.LANCZOS)
  return np.asarray(pil.crop((left, top, left + size, top + size)))


def square_depth(depth: np.ndarray, size: int) -> np.ndarray:
  """float32 [H, W] -> [size, size]: square_image's resize and crop, by the
  nearest sample (a depth averaged across an edge is a surface nowhere)."""
  h, w = depth.shape[:2]
  _, new_w, new_h, left, top = _square_box(w, h, size)
  pil = Image.fromarray(np.asarray(depth, np.float32), mode="F")
  if (new_w, new_h) != (w, h):
    pil = pil.resize((new_w, new_h), Image.Resampling.NEAREST)
  return np.asarray(pil.crop((left, top, left + size, top + size)))


def enclosed_regions(mask: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
  """(regions, count, edge): mask's connected regions (scipy labels, 0 off
  the mask), their count, and the labels that reach the image border.

  A region of empty pixels that reaches the border may be sky; one that
  does not is a hole in something drawn (synthesize.enclosed_holes,
  stereo.fill_planar).
  """
  from scipy import ndimage  # pylint: disable=g-import-not-at-top
  regions, count = ndimage.label(mask)
  edge = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0],
                                   regions[:, -1]]))
  return regions, count, edge
