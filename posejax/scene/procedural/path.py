"""Hand-held camera paths that close their loop: a walk and an orbit.

The walker goes round `place.Loop` at walking speed with a camera held at
about 1.5 m: the centre line is a superellipse rescaled to the walk's
length, the speed breathes by a few percent, the step bob and sway are
there at step frequency, and the view turns away from the loop's `look_from`
point (towards the structures) with a slow pan on top. Every periodic term
has a whole number of cycles per walk, so the last frame leads smoothly back
into the first: the path is a true loop, and SfM can close it.
"""

from __future__ import annotations

import numpy as np

from posejax import geometry
from posejax.scene.procedural import place as pl

EYE_HEIGHT = 1.5
SPEED = 1.3          # m/s
STEP_HZ = 1.8        # footsteps per second


def _superellipse(u, a, b, n):
  """Points of |x/a|^n + |y/b|^n = 1 at polar angle 2*pi*u (smooth in u,
  unlike the cos^(2/n) form whose derivative blows up at the axes)."""
  t = 2 * np.pi * np.asarray(u)
  c, s = np.cos(t), np.sin(t)
  r = (np.abs(c / a) ** n + np.abs(s / b) ** n) ** (-1.0 / n)
  return np.stack([r * c, r * s], -1)


def _perimeter(a, b, n, samples=8192):
  pts = _superellipse(np.linspace(0, 1, samples + 1), a, b, n)
  return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def _cycles(duration_s: float, hz: float) -> int:
  return max(1, int(round(duration_s * hz)))


def walk(loop: pl.Loop, num_frames: int, fps: float, seed: int):
  """Camera poses of a walk of num_frames at fps -> (R_WC [N,3,3], p [N,3]).

  Frame i is at t = i / fps; frame num_frames would coincide with frame 0.
  """
  rng = np.random.default_rng([seed, 7177])
  duration = num_frames / fps
  length = SPEED * duration
  a, b = loop.half
  # Uniform rescale so `laps` laps of the loop have the walk's length.
  scale = length / loop.laps / _perimeter(a, b, loop.power)
  a, b = a * scale, b * scale
  # Arc-length parametrisation of one lap (dense table, inverted).
  dense = np.linspace(0, 1, 8193)
  pts = _superellipse(dense, a, b, loop.power)
  arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
  lap_len = arc[-1]
  t = np.arange(num_frames) / fps
  tau = t / duration  # 0..1 over the walk
  # Walking speed varies by ~5 % but integrates to the same length.
  k = _cycles(duration, 1 / 20.0)
  amp, phi = 0.05 * length / (2 * np.pi * k), rng.uniform(0, 2 * np.pi)
  s = length * tau + amp * (np.sin(2 * np.pi * k * tau + phi) - np.sin(phi))
  lap = s / lap_len
  along = lap % 1.0 * lap_len
  xy = np.stack([np.interp(along, arc, pts[:, 0]),
                 np.interp(along, arc, pts[:, 1])], -1)
  # Successive laps drift in and out by up to 12 % (distinct viewpoints).
  if loop.laps > 1:
    xy *= (1 + 0.12 * np.sin(2 * np.pi * tau))[:, None]
  xy += np.asarray(loop.center)
  def wave(period_s, amp, phase=0.0):
    # Whole cycles per walk, so frame N would equal frame 0.
    return amp * np.sin(2 * np.pi * _cycles(duration, 1 / period_s) * tau + phase)

  # Step bob (vertical, twice per stride) and lateral sway (once per stride).
  stride = 2 / STEP_HZ
  tangent = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)  # the path is closed
  tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
  normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1)
  xy = xy + wave(stride, 0.015)[:, None] * normal
  z = EYE_HEIGHT + wave(stride / 2, 0.02) + wave(15.0, 0.03)
  # Heading: away from look_from, leaning a little into the walking
  # direction, plus a slow pan.
  out = xy - np.asarray(loop.look_from)
  out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
  view = out + 0.15 * tangent
  yaw = np.rad2deg(np.arctan2(-view[:, 0], view[:, 1]))  # yaw 0 looks along +y
  yaw = np.rad2deg(np.unwrap(np.deg2rad(yaw)))
  pan = wave(9.0, 12.0, rng.uniform(0, 2 * np.pi))
  pan += wave(4.0, 4.0, rng.uniform(0, 2 * np.pi))
  # Hand shake: pitch and roll sway of a couple of degrees.
  pitch = loop.pitch_deg + wave(6.0, 2.0, rng.uniform(0, 6))
  pitch += wave(stride / 2, 0.6, rng.uniform(0, 6))
  roll = wave(5.0, 1.5, rng.uniform(0, 6))
  roll += wave(stride, 0.5, rng.uniform(0, 6))
  pyr = np.stack([pitch, geometry.wrap_deg(yaw + pan), roll], -1)
  r_wc = geometry.matrix_from_euler(pyr)
  p = np.concatenate([xy, z[:, None]], -1)
  return r_wc, p


def orbit(spec: pl.Orbit, num_frames: int, fps: float, seed: int,
          free_roll_deg: float = 0.0):
  """Camera poses circling spec.center, looking down at it -> (R_WC, p).

  The camera is raised and lowered twice per lap between spec.heights and
  pitches down over spec.pitch_deg, out of phase with the height (so the
  capture covers heights and pitches independently); its heading points at
  the centre with a small pan, and it rolls and shakes like the walk's.
  With free_roll_deg the hand also turns the phone about its viewing axis,
  over +- that many degrees several times per lap, as a handheld capture
  looking down at a floor does (whose image-right axes then say nothing
  about gravity).
  """
  rng = np.random.default_rng([seed, 7178])
  duration = num_frames / fps
  tau = np.arange(num_frames) / num_frames
  phi = 2 * np.pi * spec.laps * tau + rng.uniform(0, 2 * np.pi)

  def wave(cycles, amp, phase=0.0):
    return amp * np.sin(2 * np.pi * cycles * tau + phase)

  # An off-centre orbit that breathes a little, so views are distinct.
  radius = spec.radius * (1 + 0.08 * np.sin(3 * phi / spec.laps))
  xy = np.asarray(spec.center) + radius[:, None] * np.stack(
      [np.cos(phi), np.sin(phi)], -1)
  lo, hi = spec.heights
  z = (lo + hi) / 2 + (hi - lo) / 2 * np.sin(2 * phi)
  z += wave(_cycles(duration, 1 / 1.1), 0.02)  # hand bob
  p0, p1 = spec.pitch_deg
  pitch = (p0 + p1) / 2 + (p1 - p0) / 2 * np.cos(3 * phi)
  pitch += wave(_cycles(duration, 1 / 0.9), 0.6, rng.uniform(0, 6))
  to_centre = np.asarray(spec.center) - xy
  yaw = np.rad2deg(np.arctan2(-to_centre[:, 0], to_centre[:, 1]))
  yaw += wave(_cycles(duration, 1 / 7.0), 6.0, rng.uniform(0, 6))
  roll = wave(_cycles(duration, 1 / 5.0), 1.5, rng.uniform(0, 6))
  roll += wave(_cycles(duration, 1 / 1.1), 0.5, rng.uniform(0, 6))
  if free_roll_deg:
    roll += wave(2.5 * spec.laps, free_roll_deg, rng.uniform(0, 6))
  pyr = np.stack([pitch, geometry.wrap_deg(yaw), roll], -1)
  return geometry.matrix_from_euler(pyr), np.concatenate([xy, z[:, None]], -1)
