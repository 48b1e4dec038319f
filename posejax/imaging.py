"""The one resize/crop every photo goes through before it is stored in shards.

Real frames and synthesized photos share it, so a photo rendered at a real
frame's label pose lines up with that frame pixel for pixel: the image is
resized so its short side is `size`, then centre-cropped to size x size, and
the intrinsics follow the same map (`square_camera`).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from posejax.camera import Pinhole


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
  does not is a hole in something drawn (synth.photos.enclosed_holes,
  synth.depth_fill.fill_planar).
  """
  from scipy import ndimage  # pylint: disable=g-import-not-at-top
  regions, count = ndimage.label(mask)
  edge = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0],
                                   regions[:, -1]]))
  return regions, count, edge


class ImageError(ValueError):
  """An image or camera that cannot be read or resampled."""


def to_rgb8(image, where: str = "image") -> np.ndarray:
  """Any image a user hands over -> uint8 [H, W, 3].

  PIL images of any mode (grey, palette, RGBA, CMYK, 16-bit, float) or
  arrays [H, W], [H, W, 1|3|4]. 16-bit values are scaled to 8 bits, not
  clipped (a 16-bit grey PNG through PIL's convert("RGB") comes out white);
  floats are taken as [0, 1]; alpha is dropped.
  """
  if isinstance(image, Image.Image):
    if image.mode.startswith("I;16") or image.mode in ("I", "F"):
      image = np.asarray(image)
    else:
      return np.asarray(image.convert("RGB"))
  arr = np.asarray(image)
  if arr.ndim == 3 and arr.shape[-1] in (1, 3, 4):
    arr = arr[..., :3] if arr.shape[-1] != 1 else arr[..., 0]
  elif arr.ndim != 2:
    raise ImageError(f"{where}: shape {arr.shape} is not an image ([H, W] "
                     "or [H, W, 1|3|4])")
  if arr.dtype == np.uint8:
    pass
  elif arr.dtype.kind == "f":
    if not np.all(np.isfinite(arr)):
      raise ImageError(f"{where}: has NaN or infinite pixels")
    arr = np.rint(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)
  elif arr.dtype.kind in "ui":
    wide = arr.dtype.itemsize > 1 and (arr.dtype == np.uint16 or
                                       arr.max(initial=0) > 255)
    if wide:  # 16-bit range: 65535 -> 255
      arr = np.rint(np.clip(arr, 0, 65535) / 257.0)
    arr = np.clip(arr, 0, 255).astype(np.uint8)
  else:
    raise ImageError(f"{where}: pixels of type {arr.dtype} are not an image")
  if arr.ndim == 2:
    arr = np.repeat(arr[..., None], 3, axis=-1)
  return np.ascontiguousarray(arr)


def read_rgb(path) -> np.ndarray:
  """An image file -> uint8 [H, W, 3] (to_rgb8's modes); ImageError names it."""
  try:
    with Image.open(path) as im:
      im.load()
      return to_rgb8(im, str(path))
  except (OSError, ValueError, SyntaxError) as e:
    if isinstance(e, ImageError):
      raise
    raise ImageError(f"{path}: cannot read image: {e}") from None


def scaled_camera(camera: dict, width: int, height: int) -> dict:
  """scene.json's camera entry for the same lens imaging at width x height
  (distortion coefficients act on normalized coordinates: unchanged)."""
  sx, sy = width / int(camera["width"]), height / int(camera["height"])
  p = [float(v) for v in camera["params"]]
  if camera["model"] in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
    p[:3] = [p[0] * sx, p[1] * sx, p[2] * sy]
  else:  # PINHOLE, OPENCV and the rest: fx, fy, cx, cy first
    p[:4] = [p[0] * sx, p[1] * sy, p[2] * sx, p[3] * sy]
  return {**camera, "width": int(width), "height": int(height), "params": p}


def _distort(model: str, params, x, y):
  """COLMAP camera models: normalized pinhole coords -> distorted ones."""
  if model in ("PINHOLE", "SIMPLE_PINHOLE"):
    return x, y
  r2 = x * x + y * y
  if model == "SIMPLE_RADIAL":
    radial = params[3] * r2
    return x * (1 + radial), y * (1 + radial)
  if model == "RADIAL":
    radial = params[3] * r2 + params[4] * r2 * r2
    return x * (1 + radial), y * (1 + radial)
  if model == "OPENCV":
    k1, k2, p1, p2 = params[4:8]
    radial = k1 * r2 + k2 * r2 * r2
    return (x * (1 + radial) + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * (1 + radial) + 2 * p2 * x * y + p1 * (r2 + 2 * y * y))
  raise ImageError(f"camera model {model!r} is not supported for "
                   "undistortion (PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, "
                   "RADIAL, OPENCV are)")


def undistort_map(camera: dict, pinhole: Pinhole) -> np.ndarray | None:
  """Source pixel (x, y) [H, W, 2] in the stored frame per pinhole pixel.

  scene.json's frames/ keep the camera's distortion while `pinhole` is the
  undistorted camera that labels, shards and renders use; the textures and
  stereo must be on that pinhole too. None when nothing needs resampling.
  """
  model, params = camera.get("model", "PINHOLE"), list(camera.get("params",
                                                                  []))
  same = (int(camera.get("width", pinhole.width)) == pinhole.width and
          int(camera.get("height", pinhole.height)) == pinhole.height)
  if model in ("PINHOLE", "SIMPLE_PINHOLE") and same:
    return None
  if model == "SIMPLE_PINHOLE" or model in ("SIMPLE_RADIAL", "RADIAL"):
    fx = fy = params[0]
    cx, cy = params[1], params[2]
  else:
    fx, fy, cx, cy = params[:4]
  v, u = np.mgrid[0:pinhole.height, 0:pinhole.width] + 0.5
  x = (u - pinhole.cx) / pinhole.fx
  y = (v - pinhole.cy) / pinhole.fy
  xd, yd = _distort(model, params, x, y)
  return np.stack([xd * fx + cx, yd * fy + cy], -1).astype(np.float32)


def undistort(image: np.ndarray, undistort_map) -> np.ndarray:
  """Resamples a frame onto the pinhole camera (bilinear); no pycolmap."""
  if undistort_map is None:
    return image
  from scipy import ndimage  # pylint: disable=g-import-not-at-top
  # map_coordinates indexes pixel centres at integers: shift by 0.5.
  coords = [undistort_map[..., 1] - 0.5, undistort_map[..., 0] - 0.5]
  out = np.stack([ndimage.map_coordinates(image[..., c].astype(np.float32),
                                          coords, order=1, mode="nearest")
                  for c in range(3)], -1)
  return np.clip(np.rint(out), 0, 255).astype(np.uint8)
