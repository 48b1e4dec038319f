"""What a phone's video does to the frames of a procedural capture.

A real capture's frames are not clean renders: the shutter stays open
while the hand moves (motion blur along the path), the sensor adds noise,
and auto-exposure drifts as the view turns toward bright or dark parts of
the place. Each of these degrades the plane-sweep stereo the dense model
is built from, and clean renders hid that: the procedural places rendered
at 19-22 dB while real captures gave shreds (docs/synthesis.md). With
`make_capture(..., phone=True)` (`prepare --scene S --phone`) the built-in
places get all three, deterministically per seed; the labels stay the
frames' true poses (at the middle of the exposure).

Lens distortion is not simulated (the renderer is a pinhole).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posejax import geometry


@dataclasses.dataclass(frozen=True)
class Phone:
  shutter: float = 0.5        # exposure as a fraction of the frame interval
  blur_samples: int = 4       # renders averaged over the exposure
  noise_std: float = 3.0      # sensor noise (0-255 grey levels, Gaussian)
  exposure_ev: float = 0.5    # auto-exposure swing, +- stops
  exposure_period_s: float = 6.0  # its period


def exposure_pose(r_wc, p, i: int, offset: float):
  """The pose `offset` frames after frame i (negative: before), between the
  neighbouring frames' poses (slerp and lerp); clamped at the ends."""
  n = len(p)
  t = float(np.clip(i + offset, 0, n - 1))
  lo = int(np.floor(t))
  hi = min(lo + 1, n - 1)
  w = t - lo
  q = geometry.slerp(geometry.quat_from_matrix(r_wc[lo]),
                     geometry.quat_from_matrix(r_wc[hi]), w)
  return geometry.matrix_from_quat(q), (1 - w) * p[lo] + w * p[hi]


def frame(render, r_wc, p, i: int, fps: float, spec: Phone,
          rng: np.random.Generator, phase: float) -> np.ndarray:
  """Frame i as the phone records it: `render(r_wc, p) -> rgb uint8` at
  poses over the exposure, averaged, exposed and noised."""
  offsets = (np.linspace(-0.5, 0.5, spec.blur_samples) * spec.shutter
             if spec.blur_samples > 1 else [0.0])
  acc = None
  for off in offsets:
    r, c = exposure_pose(r_wc, p, i, off)
    img = render(r, c).astype(np.float64)
    acc = img if acc is None else acc + img
  img = acc / len(offsets)
  gain = 2.0 ** (spec.exposure_ev * np.sin(
      2 * np.pi * i / (fps * spec.exposure_period_s) + phase))
  img = img * gain + rng.normal(0.0, spec.noise_std, img.shape)
  return np.clip(np.round(img), 0, 255).astype(np.uint8)
