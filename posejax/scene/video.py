"""Frames in: decode a video and sample it at a rate, or read an image folder.

Frames are streamed to `frames/<name>.jpg` one at a time, so a long video
never sits in memory. Names are stable ids: the 0-based index of the frame
in the video (`frame_{i:06d}`), or the file stem for an image folder.
"""

from __future__ import annotations

import dataclasses
import pathlib
import warnings
from typing import Iterator

import numpy as np
from PIL import Image
from tqdm import tqdm

from posejax import atomic

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
JPEG_QUALITY = 95


class InputError(ValueError):
  """An input video or image folder that cannot be used; names the file."""


@dataclasses.dataclass
class Frames:
  """What was written: frame names in order and their common size."""
  names: list[str]
  width: int
  height: int
  source_fps: float | None = None
  step: int | None = None  # video frames per sampled frame


def frame_name(index: int) -> str:
  return f"frame_{index:06d}"


def resized(image: np.ndarray, max_size: int | None) -> np.ndarray:
  """Downscales so the long side is at most max_size (never upscales)."""
  h, w = image.shape[:2]
  if not max_size or max(h, w) <= max_size:
    return image
  s = max_size / max(h, w)
  size = (max(1, round(w * s)), max(1, round(h * s)))
  return np.asarray(Image.fromarray(image).resize(
      size, Image.Resampling.LANCZOS))


def resized_to(image: np.ndarray, width: int, height: int) -> np.ndarray:
  return np.asarray(Image.fromarray(image).resize(
      (width, height), Image.Resampling.LANCZOS))


def write_jpeg(image: np.ndarray, path: pathlib.Path) -> None:
  with atomic.writing(path) as f:
    Image.fromarray(image).save(f, format="JPEG", quality=JPEG_QUALITY)


def _open_video(path: pathlib.Path):
  import av  # pylint: disable=g-import-not-at-top
  if not path.exists():
    raise InputError(f"{path}: no such file")
  if path.is_dir():
    raise InputError(f"{path}: is a directory, not a video (use --images)")
  try:
    container = av.open(str(path))
  except (av.error.FFmpegError, UnicodeDecodeError) as e:
    raise InputError(f"{path}: not a readable video ({e})") from None
  if not container.streams.video:
    container.close()
    raise InputError(f"{path}: has no video stream (zero frames)")
  return container


def decode(path, fps: float = 3.0) -> Iterator[tuple[int, np.ndarray]]:
  """Yields (video frame index, RGB uint8 frame) for every sampled frame.

  Every round(native_fps / fps)-th frame is kept, counting from frame 0, so
  a 30 fps video at --fps 3 keeps frames 0, 10, 20, ...
  """
  path = pathlib.Path(path)
  container = _open_video(path)
  step = sampling_step(container, fps)
  import av  # pylint: disable=g-import-not-at-top
  try:
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    for i, frame in enumerate(container.decode(stream)):
      if i % step == 0:
        yield i, frame.to_ndarray(format="rgb24")
  except av.error.FFmpegError as e:
    raise InputError(f"{path}: decoding failed ({e})") from None
  finally:
    container.close()


def sampling_step(container, fps: float) -> int:
  if fps <= 0:
    raise InputError(f"--fps must be positive, got {fps}")
  rate = container.streams.video[0].average_rate
  native = float(rate) if rate else 30.0
  return max(1, round(native / fps))


def video_fps(path) -> float | None:
  container = _open_video(pathlib.Path(path))
  try:
    rate = container.streams.video[0].average_rate
    return float(rate) if rate else None
  finally:
    container.close()


def extract_video(path, out_dir, fps: float = 3.0,
                  max_size: int | None = None, min_frames: int = 3) -> Frames:
  """Samples a video into out_dir/frame_XXXXXX.jpg."""
  path, out_dir = pathlib.Path(path), pathlib.Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  native = video_fps(path)
  step = max(1, round((native or 30.0) / fps)) if fps > 0 else None
  names, size = [], None
  for index, image in tqdm(decode(path, fps), desc="decode video",
                           unit="frame", leave=False):
    image = resized(image, max_size)
    if size is None:
      size = image.shape[1::-1]
    name = frame_name(index)
    write_jpeg(image, out_dir / f"{name}.jpg")
    names.append(name)
  if not names:
    raise InputError(f"{path}: contains zero decodable frames")
  if len(names) < min_frames:
    raise InputError(f"{path}: only {len(names)} frame(s) at --fps {fps}; "
                     f"need at least {min_frames} (raise --fps or use a "
                     "longer video)")
  return Frames(names, size[0], size[1], native, step)


def list_images(folder) -> list[pathlib.Path]:
  folder = pathlib.Path(folder)
  if not folder.exists():
    raise InputError(f"{folder}: no such directory")
  if not folder.is_dir():
    raise InputError(f"{folder}: is not a directory of images")
  files = sorted(p for p in folder.iterdir()
                 if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
  stems = [p.stem for p in files]
  dups = {s for s in stems if stems.count(s) > 1}
  if dups:
    raise InputError(f"{folder}: several files share the name(s) "
                     f"{sorted(dups)[:5]}; names must be unique ids")
  return files


def extract_folder(folder, out_dir, max_size: int | None = None,
                   min_frames: int = 3) -> Frames:
  """Copies an image folder into out_dir/<stem>.jpg (one size for all)."""
  folder, out_dir = pathlib.Path(folder), pathlib.Path(out_dir)
  files = list_images(folder)
  if not files:
    raise InputError(f"{folder}: contains no images "
                     f"({', '.join(IMAGE_SUFFIXES)})")
  if len(files) < min_frames:
    raise InputError(f"{folder}: only {len(files)} image(s); need at least "
                     f"{min_frames}")
  out_dir.mkdir(parents=True, exist_ok=True)
  names, size = [], None
  for f in tqdm(files, desc="read images", unit="image", leave=False):
    try:
      with Image.open(f) as im:
        image = np.asarray(im.convert("RGB"))
    except OSError as e:
      raise InputError(f"{f}: not a readable image ({e})") from None
    image = resized(image, max_size)
    if size is None:
      size = image.shape[1::-1]
    elif image.shape[1::-1] != size:
      # One camera for the whole capture: SfM and the shards assume it.
      raise InputError(f"{f}: size {image.shape[1]}x{image.shape[0]} differs "
                       f"from the first image's {size[0]}x{size[1]}")
    write_jpeg(image, out_dir / f"{f.stem}.jpg")
    names.append(f.stem)
  return Frames(names, size[0], size[1])


def load_frame(frames_dir, name: str) -> np.ndarray:
  with Image.open(pathlib.Path(frames_dir) / f"{name}.jpg") as im:
    return np.asarray(im.convert("RGB"))


def split_names(names: list[str], every: int = 9) -> dict[str, list[str]]:
  """Every `every`-th frame (the 9th, 18th, ...) becomes testA, in order.

  Chosen before any reconstruction, as in the paper (1,200 : 150 = 8 : 1).
  every <= 0 holds nothing out.
  """
  if every <= 0:
    return {"train": list(names), "testA": []}
  test = [n for j, n in enumerate(names) if j % every == every - 1]
  if not test and len(names) > 1:
    warnings.warn(f"{len(names)} frames with --test_every {every}: testA is "
                  "empty")
  held = set(test)
  return {"train": [n for n in names if n not in held], "testA": test}
