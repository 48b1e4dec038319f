"""Frames in: video sampling, image folders, the split, and bad inputs."""

import av
import numpy as np
import pytest
from PIL import Image

from posejax.scene import video


def write_video(path, n, size=(96, 64), fps=30, seed=0):
  """n frames of a moving noise texture; frame i's mean encodes i."""
  rng = np.random.default_rng(seed)
  base = rng.integers(0, 256, (size[1], size[0] * 4, 3), np.uint8)
  with av.open(str(path), "w") as out:
    stream = out.add_stream("mpeg4", rate=fps)
    stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
    out.start_encoding()  # so that n = 0 still writes a (frameless) file
    for i in range(n):
      frame = np.ascontiguousarray(base[:, i * 2 % (size[0] * 3):][:, :size[0]])
      for packet in stream.encode(av.VideoFrame.from_ndarray(frame, "rgb24")):
        out.mux(packet)
    for packet in stream.encode():
      out.mux(packet)


def test_video_sampled_at_fps_with_stable_names(tmp_path):
  write_video(tmp_path / "v.mp4", 45)
  frames = video.extract_video(tmp_path / "v.mp4", tmp_path / "frames", fps=3)
  assert frames.names == [f"frame_{i:06d}" for i in (0, 10, 20, 30, 40)]
  assert (frames.width, frames.height, frames.step) == (96, 64, 10)
  assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
      f"{n}.jpg" for n in frames.names]


def test_sampled_frame_is_the_decoded_frame(tmp_path):
  write_video(tmp_path / "v.mp4", 25)
  frames = dict(video.decode(tmp_path / "v.mp4", fps=15))
  assert sorted(frames) == list(range(0, 25, 2))
  all_frames = dict(video.decode(tmp_path / "v.mp4", fps=30))
  np.testing.assert_array_equal(frames[12], all_frames[12])


def test_resize_keeps_aspect_and_never_upscales(tmp_path):
  write_video(tmp_path / "v.mp4", 12, size=(160, 96))
  frames = video.extract_video(tmp_path / "v.mp4", tmp_path / "f", fps=10,
                               max_size=80)
  assert (frames.width, frames.height) == (80, 48)
  img = np.zeros((10, 20, 3), np.uint8)
  assert video.resized(img, 100).shape == img.shape


def test_missing_and_non_video_files_fail_clearly(tmp_path):
  with pytest.raises(video.InputError, match="nope.mp4: no such file"):
    video.extract_video(tmp_path / "nope.mp4", tmp_path / "f")
  txt = tmp_path / "notes.mp4"
  txt.write_text("this is not a video\n" * 50)
  with pytest.raises(video.InputError, match="notes.mp4: not a readable video"):
    video.extract_video(txt, tmp_path / "f")
  img = tmp_path / "photo.png"
  Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(img)
  with pytest.raises(video.InputError, match="photo.png"):
    video.extract_video(img, tmp_path / "f")


def test_zero_and_too_few_frames_fail_clearly(tmp_path):
  write_video(tmp_path / "empty.mp4", 0)
  with pytest.raises(video.InputError, match="empty.mp4: .*zero frames"):
    video.extract_video(tmp_path / "empty.mp4", tmp_path / "f")
  write_video(tmp_path / "short.mp4", 12)
  with pytest.raises(video.InputError, match="short.mp4: only 2 frame"):
    video.extract_video(tmp_path / "short.mp4", tmp_path / "g", fps=3)


def test_image_folder(tmp_path):
  src = tmp_path / "imgs"
  src.mkdir()
  for i in (3, 1, 2):
    Image.fromarray(np.full((30, 40, 3), i * 40, np.uint8)).save(
        src / f"im{i}.png")
  (src / "readme.txt").write_text("not an image")
  frames = video.extract_folder(src, tmp_path / "f")
  assert frames.names == ["im1", "im2", "im3"]
  im2 = video.load_frame(tmp_path / "f", "im2")
  assert im2.mean() == pytest.approx(80, abs=2)
  Image.fromarray(np.zeros((31, 40, 3), np.uint8)).save(src / "im4.png")
  with pytest.raises(video.InputError, match="im4.png: size 40x31 differs"):
    video.extract_folder(src, tmp_path / "g")
  (tmp_path / "none").mkdir()
  with pytest.raises(video.InputError, match="contains no images"):
    video.extract_folder(tmp_path / "none", tmp_path / "h")


def test_split_every_kth_frame_is_testA():
  names = [f"f{i}" for i in range(20)]
  split = video.split_names(names, 9)
  assert split["testA"] == ["f8", "f17"]
  assert set(split["train"]) | set(split["testA"]) == set(names)
  assert not set(split["train"]) & set(split["testA"])
  assert video.split_names(names, 0)["testA"] == []
