"""Localization errors and their summaries (docs/evaluation.md, "Metrics").

Position error is the distance between camera centres in metres; rotation
error is the geodesic angle between the two rotations, taken from the label
rows' quaternions (never from Euler differences, which are wrong near the
poles and at the +-180 wrap). A summary holds median and mean of both and
the recall at the thresholds the relocalization literature reports, and,
as a diagnosis of which angle a model misses, the median |difference| of
each Euler angle (`angle_errors`).
"""

from __future__ import annotations

import numpy as np

from posejax import geometry

# (metres, degrees): a frame counts at a threshold when both errors are within.
THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (1.0, 1.0), (5.0, 10.0))


def recall_key(metres: float, degrees: float) -> str:
  return f"recall_{metres:g}m_{degrees:g}deg"


def errors(pred_rows, true_rows) -> tuple[np.ndarray, np.ndarray]:
  """[N, 10] predicted and true label rows -> (position m [N], rotation deg [N])."""
  pred = np.asarray(pred_rows, np.float64)
  true = np.asarray(true_rows, np.float64)
  width = len(geometry.LABEL_COLUMNS)
  if pred.shape != true.shape or pred.ndim != 2 or pred.shape[1] != width:
    raise ValueError(f"errors needs two [N, {width}] label-row arrays, got "
                     f"{pred.shape} and {true.shape}")
  if not np.all(np.isfinite(pred)):
    bad = int(np.sum(~np.all(np.isfinite(pred), axis=1)))
    raise ValueError(f"{bad} of {len(pred)} predicted rows are not finite")
  return geometry.label_errors(pred, true)


def angle_errors(pred_rows, true_rows) -> np.ndarray:
  """[N, 3] |pitch|, |yaw|, |roll| differences in degrees, wrapped.

  A diagnosis only (which angle is missed, e.g. a model answering the mean
  roll); the rotation error stays the geodesic angle of `errors`.
  """
  pyr = [geometry.euler_from_matrix(geometry.pose_from_label(
      np.asarray(rows, np.float64))[0]) for rows in (pred_rows, true_rows)]
  return np.abs(geometry.wrap_deg(pyr[0] - pyr[1]))


def summarize_angles(pred_rows, true_rows) -> dict:
  """{"median_abs_pitch_deg": ..., "median_abs_yaw_deg": ..., ...}."""
  med = np.median(angle_errors(pred_rows, true_rows), axis=0)
  return {f"median_abs_{name}_deg": float(v)
          for name, v in zip(("pitch", "yaw", "roll"), med)}


def summarize(position_m, rotation_deg) -> dict:
  """Median, mean, 90th percentile and recalls of per-frame errors."""
  pos = np.asarray(position_m, np.float64)
  rot = np.asarray(rotation_deg, np.float64)
  if pos.shape != rot.shape or pos.ndim != 1:
    raise ValueError(f"summarize needs two [N] arrays, got {pos.shape} and "
                     f"{rot.shape}")
  if not len(pos):
    raise ValueError("summarize needs at least one frame")
  out = {
      "count": int(len(pos)),
      "median_position_m": float(np.median(pos)),
      "median_rotation_deg": float(np.median(rot)),
      "mean_position_m": float(np.mean(pos)),
      "mean_rotation_deg": float(np.mean(rot)),
      "p90_position_m": float(np.percentile(pos, 90)),
      "p90_rotation_deg": float(np.percentile(rot, 90)),
  }
  for metres, degrees in THRESHOLDS:
    out[recall_key(metres, degrees)] = float(
        np.mean((pos <= metres) & (rot <= degrees)))
  return out


def evaluate_rows(pred_rows, true_rows) -> dict:
  """Summary of predicted against true label rows."""
  return summarize(*errors(pred_rows, true_rows))


def cdf(values) -> tuple[np.ndarray, np.ndarray]:
  """Sorted values and the fraction of frames at or below each (for plots)."""
  v = np.sort(np.asarray(values, np.float64))
  return v, np.arange(1, len(v) + 1) / max(len(v), 1)
