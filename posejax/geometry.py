"""Pose conventions: the one module that converts rotations (docs/conventions.md).

World W: right-handed, z up. Camera C: OpenCV/COLMAP (x right, y down,
z forward). A pose is (R_WC, p): camera-to-world rotation and camera centre.
Quaternions are (qw, qx, qy, qz) of R_CW = R_WC^T with qw >= 0, as COLMAP's
images.txt and Cambridge Landmarks store them. The paper's Euler angles
[pitch, yaw, roll] (degrees) are defined by

    R_WC = Rz(yaw) @ Rx(pitch) @ Ry(roll) @ R0,

R0 being the camera-to-world rotation of a level camera looking along +y.

Every function is vectorized over leading batch dimensions and accepts numpy
or jax arrays; a jax input gives a jax output, so losses can call them too.
The camera model (intrinsics, projection) is posejax.camera; the fits the
scene's world alignment is made of (Sim(3), gravity) are posejax.scene.fitting.
"""

from __future__ import annotations

import numpy as np

# Level camera looking along +y, image-down = world -z (columns: cam x, y, z).
R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# OpenGL/NeRF camera axes (x right, y up, z back) <-> OpenCV (y down, z fwd).
GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


def _xp(*arrays):
  """numpy, or jax.numpy when any input is a jax array."""
  for a in arrays:
    if type(a).__module__.startswith("jax"):
      import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
      return jnp
  return np


def _rot_x(a, xp):
  c, s, o, z = xp.cos(a), xp.sin(a), xp.ones_like(a), xp.zeros_like(a)
  return _stack3x3(o, z, z, z, c, -s, z, s, c, xp)


def _rot_y(a, xp):
  c, s, o, z = xp.cos(a), xp.sin(a), xp.ones_like(a), xp.zeros_like(a)
  return _stack3x3(c, z, s, z, o, z, -s, z, c, xp)


def _rot_z(a, xp):
  c, s, o, z = xp.cos(a), xp.sin(a), xp.ones_like(a), xp.zeros_like(a)
  return _stack3x3(c, -s, z, s, c, z, z, z, o, xp)


def _stack3x3(a, b, c, d, e, f, g, h, i, xp):
  rows = [xp.stack(r, axis=-1) for r in ((a, b, c), (d, e, f), (g, h, i))]
  return xp.stack(rows, axis=-2)


def _swap(m, xp):
  return xp.swapaxes(m, -1, -2)


def wrap_deg(a):
  """Wraps angles (degrees) to (-180, 180]."""
  xp = _xp(a)
  a = xp.asarray(a)
  # mod, not a - 360 * ceil(...): the latter can round past 180 by an ulp.
  r = xp.mod(a + 180.0, 360.0) - 180.0
  return xp.where(r <= -180.0, r + 360.0, r)


def matrix_from_euler(pyr_deg):
  """[..., 3] (pitch, yaw, roll) in degrees -> [..., 3, 3] R_WC."""
  xp = _xp(pyr_deg)
  pyr = xp.deg2rad(xp.asarray(pyr_deg, dtype=xp.float64 if xp is np else None))
  pitch, yaw, roll = pyr[..., 0], pyr[..., 1], pyr[..., 2]
  m = _rot_z(yaw, xp) @ _rot_x(pitch, xp) @ _rot_y(roll, xp)
  return m @ xp.asarray(R0, dtype=m.dtype)


def euler_from_matrix(r_wc):
  """[..., 3, 3] R_WC -> [..., 3] (pitch, yaw, roll) in degrees.

  Pitch lies in [-90, 90], yaw and roll in (-180, 180]. At gimbal lock
  (pitch = +-90) only yaw +- roll is defined; roll is then set to 0, and yaw
  is always solved last from the residual rotation so that
  matrix_from_euler(euler_from_matrix(R)) == R holds near the lock too.
  """
  xp = _xp(r_wc)
  r_wc = xp.asarray(r_wc)
  m = r_wc @ xp.asarray(R0.T, dtype=r_wc.dtype)  # = Rz(yaw) Rx(pitch) Ry(roll)
  cos_pitch = xp.hypot(m[..., 2, 0], m[..., 2, 2])
  pitch = xp.arctan2(m[..., 2, 1], cos_pitch)
  locked = cos_pitch < 1e-12
  roll = xp.where(locked, 0.0, xp.arctan2(-m[..., 2, 0], m[..., 2, 2]))
  rz = m @ _swap(_rot_y(roll, xp), xp) @ _swap(_rot_x(pitch, xp), xp)
  yaw = xp.arctan2(rz[..., 1, 0], rz[..., 0, 0])
  pyr = xp.rad2deg(xp.stack([pitch, yaw, roll], axis=-1))
  return xp.concatenate([pyr[..., :1], wrap_deg(pyr[..., 1:])], axis=-1)


def quat_from_matrix(r):
  """[..., 3, 3] rotation -> [..., 4] unit quaternion (qw, qx, qy, qz), qw >= 0.

  Shepperd's method: pick the largest of the four squared components so the
  division is well conditioned. At qw == 0 the sign is fixed by making the
  first non-zero of (qx, qy, qz) positive, so the output is unique.
  """
  xp = _xp(r)
  r = xp.asarray(r)
  r00, r11, r22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
  tr = r00 + r11 + r22
  cands = []
  # Each candidate is 4*q*q_k for the k-th component being the pivot.
  s = xp.sqrt(xp.maximum(1.0 + tr, 1e-300)) * 2
  cands.append(xp.stack([s / 4, (r[..., 2, 1] - r[..., 1, 2]) / s,
                         (r[..., 0, 2] - r[..., 2, 0]) / s,
                         (r[..., 1, 0] - r[..., 0, 1]) / s], -1))
  s = xp.sqrt(xp.maximum(1.0 + r00 - r11 - r22, 1e-300)) * 2
  cands.append(xp.stack([(r[..., 2, 1] - r[..., 1, 2]) / s, s / 4,
                         (r[..., 0, 1] + r[..., 1, 0]) / s,
                         (r[..., 0, 2] + r[..., 2, 0]) / s], -1))
  s = xp.sqrt(xp.maximum(1.0 - r00 + r11 - r22, 1e-300)) * 2
  cands.append(xp.stack([(r[..., 0, 2] - r[..., 2, 0]) / s,
                         (r[..., 0, 1] + r[..., 1, 0]) / s, s / 4,
                         (r[..., 1, 2] + r[..., 2, 1]) / s], -1))
  s = xp.sqrt(xp.maximum(1.0 - r00 - r11 + r22, 1e-300)) * 2
  cands.append(xp.stack([(r[..., 1, 0] - r[..., 0, 1]) / s,
                         (r[..., 0, 2] + r[..., 2, 0]) / s,
                         (r[..., 1, 2] + r[..., 2, 1]) / s, s / 4], -1))
  pivot = xp.argmax(xp.stack([tr, r00, r11, r22], -1), axis=-1)
  q = xp.take_along_axis(xp.stack(cands, -2), pivot[..., None, None], axis=-2)
  return canonical_quat(q[..., 0, :])


def canonical_quat(q):
  """Normalizes [..., 4] wxyz quaternions and picks the qw >= 0 sign."""
  xp = _xp(q)
  q = xp.asarray(q)
  q = q / xp.linalg.norm(q, axis=-1, keepdims=True)
  # Sign of the first component that is clearly non-zero (qw in general).
  nonzero = xp.abs(q) > 1e-12
  first = xp.argmax(nonzero, axis=-1)
  lead = xp.take_along_axis(q, first[..., None], axis=-1)
  q = xp.where(lead < 0, -q, q)
  # A qw within 1e-12 of zero may keep a negative sign; |qw| moves it by less.
  return xp.concatenate([xp.abs(q[..., :1]), q[..., 1:]], axis=-1)


def matrix_from_quat(q_wxyz):
  """[..., 4] quaternion (any norm, wxyz) -> [..., 3, 3] rotation."""
  xp = _xp(q_wxyz)
  q = xp.asarray(q_wxyz)
  q = q / xp.linalg.norm(q, axis=-1, keepdims=True)
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  return _stack3x3(
      1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
      2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
      2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y), xp)


def rotation_error_deg(r1, r2):
  """Geodesic angle (degrees) between [..., 3, 3] rotations.

  atan2(sin, cos) of the relative rotation instead of arccos of the trace:
  the same angle, but accurate for small errors where arccos loses half the
  digits, and no clamping is needed.
  """
  xp = _xp(r1, r2)
  rel = _swap(xp.asarray(r1), xp) @ xp.asarray(r2)
  cos = (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0) / 2.0
  axis = xp.stack([rel[..., 2, 1] - rel[..., 1, 2],
                   rel[..., 0, 2] - rel[..., 2, 0],
                   rel[..., 1, 0] - rel[..., 0, 1]], -1)
  sin = xp.linalg.norm(axis, axis=-1) / 2.0
  return xp.rad2deg(xp.arctan2(sin, cos))


def quat_error_deg(q1, q2):
  """Geodesic angle (degrees) between [..., 4] wxyz quaternions (any norm)."""
  return rotation_error_deg(matrix_from_quat(q1), matrix_from_quat(q2))


def position_error_m(p1, p2):
  """Euclidean distance between [..., 3] positions."""
  xp = _xp(p1, p2)
  return xp.linalg.norm(xp.asarray(p1) - xp.asarray(p2), axis=-1)


def center_from_colmap(r_cw, t):
  """COLMAP (R_CW, t) -> camera centre c = -R_CW^T t."""
  xp = _xp(r_cw, t)
  return -(_swap(xp.asarray(r_cw), xp) @ xp.asarray(t)[..., None])[..., 0]


def colmap_t_from_center(r_cw, c):
  """Camera centre c -> COLMAP translation t = -R_CW c."""
  xp = _xp(r_cw, c)
  return -(xp.asarray(r_cw) @ xp.asarray(c)[..., None])[..., 0]


def opencv_from_opengl(r_wc_gl):
  """Camera-to-world rotation with OpenGL camera axes -> OpenCV axes.

  The map flips the camera's y and z axes, so it is its own inverse and
  also serves as opengl_from_opencv.
  """
  xp = _xp(r_wc_gl)
  return xp.asarray(r_wc_gl) @ xp.asarray(GL_FROM_CV)


opengl_from_opencv = opencv_from_opengl


def slerp(q0, q1, t):
  """Spherical interpolation between [..., 4] wxyz quaternions at t in [0, 1]."""
  xp = _xp(q0, q1, t)
  q0 = xp.asarray(q0) / xp.linalg.norm(q0, axis=-1, keepdims=True)
  q1 = xp.asarray(q1) / xp.linalg.norm(q1, axis=-1, keepdims=True)
  t = xp.asarray(t)[..., None]
  dot = xp.sum(q0 * q1, axis=-1, keepdims=True)
  q1 = xp.where(dot < 0, -q1, q1)  # take the short way round
  dot = xp.abs(dot)
  theta = xp.arccos(xp.clip(dot, -1.0, 1.0))
  sin = xp.sin(theta)
  near = sin < 1e-9  # nearly equal: linear interpolation is exact enough
  safe = xp.where(near, 1.0, sin)
  w0 = xp.where(near, 1.0 - t, xp.sin((1.0 - t) * theta) / safe)
  w1 = xp.where(near, t, xp.sin(t * theta) / safe)
  return canonical_quat(w0 * q0 + w1 * q1)


def mean_rotation(r, axis: int = 0):
  """Chordal L2 mean of [..., 3, 3] rotations along `axis`: the rotation
  nearest (Frobenius) to their elementwise mean, by SVD.

  It needs no quaternion signs (q and -q are one rotation, so averaging
  quaternions depends on which sign each has), and for rotations a few
  degrees apart it is the geodesic mean to second order.
  """
  xp = _xp(r)
  m = xp.mean(xp.asarray(r), axis=axis)
  u, _, vt = xp.linalg.svd(m)
  d = xp.sign(xp.linalg.det(u @ vt))
  fix = xp.stack([xp.ones_like(d), xp.ones_like(d), d], -1)[..., None, :]
  return (u * fix) @ vt


def random_quats(n, rng: np.random.Generator):
  """n uniformly distributed rotations as wxyz quaternions (Shoemake 1992)."""
  u1, u2, u3 = rng.random((3, n))
  a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
  q = np.stack([a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2),
                b * np.sin(2 * np.pi * u3), b * np.cos(2 * np.pi * u3)], -1)
  return canonical_quat(q)


def random_rotations(n, rng: np.random.Generator):
  """n uniformly distributed rotation matrices [n, 3, 3]."""
  return matrix_from_quat(random_quats(n, rng))


def camera_turn(angles_deg):
  """[..., 3] (tilt, pan, roll) degrees -> [..., 3, 3] turn in the camera frame.

  Turns about the camera's own x (right), y (down) and z (forward) axes:
  R = Ry(pan) @ Rx(tilt) @ Rz(roll). With
  R_WC' = R_WC @ R the camera stays where it is and looks elsewhere: tilt > 0
  looks up, pan > 0 looks right, roll > 0 turns the image clockwise.
  """
  xp = _xp(angles_deg)
  a = xp.deg2rad(xp.asarray(angles_deg, dtype=xp.float64 if xp is np else None))
  return _rot_y(a[..., 1], xp) @ _rot_x(a[..., 0], xp) @ _rot_z(a[..., 2], xp)


def turn_label(label, turn):
  """[..., 10] label rows, [..., 3, 3] camera_turn -> the turned camera's rows.

  The position stays; the rotation becomes R_WC @ turn, with quaternion and
  Euler columns both recomputed from it.
  """
  r_wc, p = pose_from_label(label)
  return label_from_pose(r_wc @ turn, p)


def pose_from_colmap(r_cw, t):
  """COLMAP's cam_from_world (R_CW, t) -> (R_WC, camera centre)."""
  r_cw = np.asarray(r_cw)
  return r_cw.T, center_from_colmap(r_cw, t)


# The label rows every stage shares: name,x,y,z,qw,qx,qy,qz,pitch,yaw,roll.
LABEL_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz", "pitch", "yaw", "roll")


def label_from_pose(r_wc, p):
  """(R_WC [..., 3, 3], p [..., 3]) -> [..., 10] label row (LABEL_COLUMNS)."""
  xp = _xp(r_wc, p)
  q_cw = quat_from_matrix(_swap(xp.asarray(r_wc), xp))
  return xp.concatenate([xp.asarray(p), q_cw, euler_from_matrix(r_wc)], -1)


def pose_from_label(label):
  """[..., 10] label row -> (R_WC, p), taking the rotation from the quaternion."""
  xp = _xp(label)
  label = xp.asarray(label)
  return _swap(matrix_from_quat(label[..., 3:7]), xp), label[..., :3]


def label_errors(pred_rows, true_rows):
  """Label rows [..., 10] -> (position error [...], geodesic rotation error
  in degrees [...]): the one error every evaluation reports."""
  r_pred, p_pred = pose_from_label(pred_rows)
  r_true, p_true = pose_from_label(true_rows)
  return position_error_m(p_pred, p_true), rotation_error_deg(r_pred, r_true)


def pose6_from_label(label):
  """[..., 10] label row -> [..., 6] paper target [x, y, z, pitch, yaw, roll]."""
  xp = _xp(label)
  label = xp.asarray(label)
  return xp.concatenate([label[..., :3], label[..., 7:10]], -1)


def pose7_from_label(label):
  """[..., 10] label row -> [..., 7] PoseNet target [x, y, z, qw, qx, qy, qz]."""
  return label[..., :7]


def matrix_from_pose6(pose6):
  """[..., 6] [x, y, z, pitch, yaw, roll] -> (R_WC, p)."""
  xp = _xp(pose6)
  pose6 = xp.asarray(pose6)
  return matrix_from_euler(pose6[..., 3:6]), pose6[..., :3]


def matrix_from_pose7(pose7):
  """[..., 7] [x, y, z, qw, qx, qy, qz] (R_CW quaternion) -> (R_WC, p)."""
  xp = _xp(pose7)
  pose7 = xp.asarray(pose7)
  return _swap(matrix_from_quat(pose7[..., 3:7]), xp), pose7[..., :3]


# Regression targets: what a head outputs, by kind. pose6 is the paper's
# Euler vector; pose7 PoseNet's xyz + quaternion; pose7sc the paper's Euler
# angles with yaw on the circle as (sin, cos), so a yaw near +-180 has no
# seam for the regressor to straddle (yaw spans the whole circle in a
# rotation sphere; pitch and roll stay well inside (-90, 90)).
TARGET_WIDTH = {"pose6": 6, "pose7": 7, "pose7sc": 7}
TARGET_NAMES = {"pose6": ("x", "y", "z", "pitch", "yaw", "roll"),
                "pose7": ("x", "y", "z", "qw", "qx", "qy", "qz"),
                "pose7sc": ("x", "y", "z", "pitch", "sin_yaw", "cos_yaw",
                            "roll")}
# Dimensions of each kind that are angles in degrees (their residuals wrap).
TARGET_ANGLE_DIMS = {"pose6": (3, 4, 5), "pose7": (), "pose7sc": (3, 6)}
# Which of the paper's six weights w = (x, y, z, pitch, yaw, roll) each
# target dimension takes.
TARGET_W_INDEX = {"pose6": (0, 1, 2, 3, 4, 5), "pose7": (0, 1, 2, 3, 4, 5, 5),
                  "pose7sc": (0, 1, 2, 3, 4, 4, 5)}


def _unknown_kind(kind: str) -> ValueError:
  return ValueError(f"target kind {kind!r}: use one of "
                    f"{', '.join(sorted(TARGET_WIDTH))}")


def target_from_label(label, kind: str):
  """[..., 10] label rows -> [..., TARGET_WIDTH[kind]] regression targets."""
  xp = _xp(label)
  label = xp.asarray(label)
  if kind == "pose6":
    return pose6_from_label(label)
  if kind == "pose7":
    return pose7_from_label(label)
  if kind == "pose7sc":
    yaw = xp.deg2rad(label[..., 8:9])
    return xp.concatenate([label[..., :3], label[..., 7:8], xp.sin(yaw),
                           xp.cos(yaw), label[..., 9:10]], -1)
  raise _unknown_kind(kind)


def matrix_from_target(target, kind: str):
  """[..., TARGET_WIDTH[kind]] head output -> (R_WC, p).

  A pose7 quaternion or a pose7sc (sin, cos) pair need not be unit: the
  quaternion is normalized and yaw is atan2(sin, cos).
  """
  xp = _xp(target)
  target = xp.asarray(target)
  if kind == "pose6":
    return matrix_from_pose6(target)
  if kind == "pose7":
    return matrix_from_pose7(target)
  if kind == "pose7sc":
    yaw = xp.rad2deg(xp.arctan2(target[..., 4], target[..., 5]))
    pyr = xp.stack([target[..., 3], yaw, target[..., 6]], -1)
    return matrix_from_euler(pyr), target[..., :3]
  raise _unknown_kind(kind)
