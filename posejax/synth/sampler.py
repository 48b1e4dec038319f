"""Where the virtual camera goes: a translation grid times a rotation sphere.

The paper moves a camera with the real intrinsics over a grid covering the
scene and turns it through a "rotation sphere" at every node. Here:

- the grid covers the walked footprint: the train camera centres (x, y)
  dilated by `margin`, at the local camera height (the height of the nearest
  train camera, so sloped ground is followed) plus `height_offsets`;
- a node is dropped when it sits within `clearance` of the dense model's
  surface, or when the straight line from the nearest train camera to it
  passes through the surface (so nodes inside walls and objects, or behind
  them, are never used);
- each node gets orientations: yaw all round, pitch and roll over ranges
  about the nearest train camera's (so the photos span the capture's own
  pitches and rolls), either fixed steps or uniform random, deterministic
  per seed;
- testB uses the grid shifted by half a step in x and y, and random
  orientations offset from the train yaw steps, so no testB pose equals a
  train pose.

Lengths are metres on a metric scene. On a scene without metric scale
(scene.json alignment.metric false) 1 "m" is taken as 2x the median spacing
between neighbouring train cameras (a walker filmed at 3 Hz moves ~0.5 m).
The grid step is chosen so the node count times the orientations per node
meets the preset's photo count.
"""

from __future__ import annotations

import dataclasses
import difflib

import numpy as np
from scipy.spatial import cKDTree

from posejax import geometry


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
  num_photos: int = 3000          # train photos wanted (the grid adapts)
  testb_fraction: float = 0.15    # testB count as a fraction of train
  margin_m: float = 1.0           # footprint dilation
  clearance_m: float = 0.3        # min distance from any dense point
  height_offsets_m: tuple = (0.0,)
  yaw_step_deg: float = 30.0      # fixed mode: yaw every step, full circle
  pitches_deg: tuple = (-10.0, 0.0, 10.0)   # about the nearest camera's
  rolls_deg: tuple = (0.0,)
  random: bool = False            # uniform random orientations instead
  orientations: int = 36          # random mode: per node
  pitch_range_deg: float = 15.0   # random mode: +- about the nearest camera's
  roll_range_deg: float = 5.0     # random mode: +- about the nearest camera's
  # Fixed mode: each train photo's pitch and roll moved by a uniform draw
  # within +- these, so the photos vary in roll (and pitch) apart from
  # where they stand; with roll only the nearest camera's, roll is a
  # function of position and the nets answered the mean roll
  # (docs/training.md, "Roll").
  pitch_jitter_deg: float = 0.0
  roll_jitter_deg: float = 0.0
  # Yaws squeezed into +- this of the nearest train camera's yaw: 180 keeps
  # the paper's all-round sphere; less spends the photos on the headings a
  # capture's queries come from (docs/training.md measures 15 and 45).
  yaw_window_deg: float = 180.0
  # A rendered photo that shows less of the model than this (the fraction of
  # its pixels with depth) is re-drawn at the same position, up to
  # `redraws` times (see `redraw`); the best try is kept either way and its
  # coverage recorded. 0 keeps every first draw (the paper's sphere as is).
  min_coverage: float = 0.0
  redraws: int = 0
  # Each train photo moved off its node by a uniform draw within +- this
  # fraction of the grid step in x and y (kept on the node when the move
  # would break the clearance or the sight line). 0 is the paper's grid:
  # every train photo on one of a few nodes, so testB, on the grid shifted
  # by half a step, sits half a cell's diagonal from every train position.
  position_jitter: float = 0.0
  # testB's pitch and roll in fixed mode: "train_span" draws them uniformly
  # over the span the train photos cover (the sphere's pitches and rolls,
  # widened by their jitter), so testB asks for new places and headings,
  # not for tilts no train photo shows; "ranges" draws them within
  # +- pitch_range_deg and roll_range_deg (the paper sphere's span, which
  # gave the demo's testB rolls of +-5 deg against none in train).
  testb_orientations: str = "train_span"


PRESETS = {
    "tiny": SamplerConfig(num_photos=48, yaw_step_deg=90.0,
                          pitches_deg=(0.0,), testb_fraction=0.34),
    # Chosen by testA and testC (photos off the path) together
    # (experiments/results/sampler_coverage.md, 3 seeds of GoogLePose-dagger):
    # 3 m either side of the walk and the walk's headings +- 45 deg, pitch
    # and roll jittered by 5 and 3 deg. Against 1 m and +- 15 deg, tuned on
    # testA alone, testC rotation went from 6.93 to 4.89 deg and its
    # render-and-refine recall at 0.25 m / 2 deg from 84 % to 90 %, the
    # lookup into the photos from 5.71 m / 9.87 deg to 3.53 m / 7.20 deg,
    # while testA gave position (0.39 -> 0.67 m; refined, both 0.01 m).
    # Re-draws below half coverage: with the full circle, 28% of the demo's
    # photos showed under 2% of the model (sky and horizon). Each train
    # photo anywhere in its grid cell (position_jitter 0.5): with position
    # anchors GoogLePose-dagger's testA position went from 0.66 m on the
    # nodes to 0.38 m (docs/training.md, "Position anchors").
    "demo": SamplerConfig(num_photos=3000, margin_m=3.0, yaw_window_deg=45.0,
                          pitch_jitter_deg=5.0, roll_jitter_deg=3.0,
                          min_coverage=0.5, redraws=4, position_jitter=0.5),
    # The demo's sampler with 20k photos (scripts/accelerator_run.sh).
    "gpu": SamplerConfig(num_photos=20_000, margin_m=3.0, yaw_window_deg=45.0,
                         pitch_jitter_deg=5.0, roll_jitter_deg=3.0,
                         min_coverage=0.5, redraws=4, position_jitter=0.5),
    "paper": SamplerConfig(num_photos=100_000, yaw_step_deg=15.0,
                           pitches_deg=(-20.0, -10.0, 0.0, 10.0, 20.0),
                           rolls_deg=(-5.0, 0.0, 5.0),
                           height_offsets_m=(-0.2, 0.0, 0.2),
                           testb_fraction=0.18),
}


class SamplerError(ValueError):
  """No usable pose could be sampled."""


def override(cfg: SamplerConfig, text: str) -> SamplerConfig:
  """cfg with "field=value,field=value" applied (synthesize --sampler).

  Tuple fields take values joined by ':' ("pitches_deg=-10:0:10"). An
  unknown field or a value of the wrong type is a SamplerError that names it.
  """
  fields = {f.name: f for f in dataclasses.fields(cfg)}
  changes = {}
  for item in filter(None, (t.strip() for t in text.split(","))):
    key, eq, value = item.partition("=")
    key = key.strip()
    if not eq or key not in fields:
      close = difflib.get_close_matches(key, fields, n=1)
      hint = f" (did you mean {close[0]}?)" if close else ""
      raise SamplerError(f"--sampler {item!r}: not a field=value of the "
                         f"sampler{hint}; fields: {', '.join(fields)}")
    default = getattr(cfg, key)
    try:
      if isinstance(default, tuple):
        changes[key] = tuple(float(v) for v in value.split(":"))
      elif isinstance(default, bool):
        if value.lower() not in ("true", "false", "1", "0"):
          raise ValueError(value)
        changes[key] = value.lower() in ("true", "1")
      else:
        changes[key] = type(default)(value)
    except ValueError:
      raise SamplerError(f"--sampler {item!r}: {value!r} is not a "
                         f"{type(default).__name__}") from None
  return dataclasses.replace(cfg, **changes)


def metre(train_p: np.ndarray, metric: bool) -> float:
  """The length used as 1 m (see the module docstring)."""
  if metric or len(train_p) < 2:
    return 1.0
  d, _ = cKDTree(train_p).query(train_p, k=2)
  return max(float(np.median(d[:, 1])) * 2.0, 1e-9)


def yaw_phase(cfg: SamplerConfig) -> float:
  """Where the fixed sphere's yaw steps start.

  0 for the all-round sphere. Half a step when the yaws are squeezed into a
  window (yaw_near_walk): the steps 0, 30, ..., 180 map onto offsets from
  the walk's heading that are not symmetric (180 goes to +window only), so
  the train photos' yaw sat on average +2.7 deg off the walk, and a model
  trained on them answered real frames 1.6 deg off (docs/synthesis.md);
  from half a step, +-15, ..., +-165 map to symmetric offsets.
  """
  return cfg.yaw_step_deg / 2.0 if cfg.yaw_window_deg < 180.0 else 0.0


def orientations_fixed(cfg: SamplerConfig, pitch0: float) -> np.ndarray:
  """[K, 3] (pitch, yaw, roll) of the fixed rotation sphere."""
  yaws = np.arange(0.0, 360.0, cfg.yaw_step_deg) + yaw_phase(cfg)
  grid = np.stack(np.meshgrid(np.asarray(cfg.pitches_deg) + pitch0, yaws,
                              np.asarray(cfg.rolls_deg), indexing="ij"), -1)
  out = grid.reshape(-1, 3)
  out[:, 1] = geometry.wrap_deg(out[:, 1])
  return out


def orientations_random(cfg: SamplerConfig, pitch0: float, n: int,
                        rng: np.random.Generator) -> np.ndarray:
  pitch = pitch0 + rng.uniform(-cfg.pitch_range_deg, cfg.pitch_range_deg, n)
  yaw = geometry.wrap_deg(rng.uniform(-180.0, 180.0, n))
  roll = rng.uniform(-cfg.roll_range_deg, cfg.roll_range_deg, n)
  return np.stack([np.clip(pitch, -90, 90), yaw, roll], -1)


TESTB_ORIENTATIONS = ("train_span", "ranges")


def orientations_testb(cfg: SamplerConfig, n: int,
                       rng: np.random.Generator) -> np.ndarray:
  """[n, 3] (pitch, yaw, roll) offsets of testB's photos, yaw all round."""
  if cfg.testb_orientations not in TESTB_ORIENTATIONS:
    raise SamplerError(f"testb_orientations={cfg.testb_orientations!r}: "
                       f"choose from {', '.join(TESTB_ORIENTATIONS)}")
  # Drawn in full either way, so the yaws (and the rng after them) are
  # those of "ranges"; train_span then redraws only pitch and roll.
  pyr = orientations_random(cfg, 0.0, n, rng)
  if cfg.random or cfg.testb_orientations == "ranges":
    return pyr
  for axis, values, jitter in ((0, cfg.pitches_deg, cfg.pitch_jitter_deg),
                               (2, cfg.rolls_deg, cfg.roll_jitter_deg)):
    lo, hi = min(values) - jitter, max(values) + jitter
    pyr[:, axis] = rng.uniform(lo, hi, n) if hi > lo else lo
  return pyr


def yaw_near_walk(yaw: np.ndarray, positions: np.ndarray,
                  train_p: np.ndarray, train_yaw: np.ndarray,
                  window_deg: float) -> np.ndarray:
  """Maps yaws in (-180, 180] linearly onto the nearest train camera's yaw
  +- window_deg, so the sphere's yaw steps stay distinct, only closer."""
  _, nearest = cKDTree(train_p).query(positions, k=1)
  offset = geometry.wrap_deg(yaw) * (window_deg / 180.0)
  return geometry.wrap_deg(train_yaw[nearest] + offset)


def per_node(cfg: SamplerConfig) -> int:
  if cfg.random:
    return cfg.orientations
  return (len(np.arange(0.0, 360.0, cfg.yaw_step_deg)) * len(cfg.pitches_deg)
          * len(cfg.rolls_deg))


def free_nodes(nodes: np.ndarray, train_p: np.ndarray,
               points: np.ndarray | None, clearance: float) -> np.ndarray:
  """[M] bool: nodes clear of the surface and in sight of the walked path."""
  if points is None or len(points) == 0:
    return np.ones(len(nodes), bool)
  tree = cKDTree(points)
  clear = tree.query(nodes, k=1)[0] > clearance
  _, nearest = cKDTree(train_p).query(nodes, k=1)
  start = train_p[nearest]
  # Sample the sight line every clearance/2; a surface point near any sample
  # means the line passes through a wall or an object.
  length = np.linalg.norm(nodes - start, axis=1)
  steps = np.maximum(2, np.ceil(length / (0.5 * clearance)).astype(int))
  ok = clear.copy()
  for i in np.nonzero(clear)[0]:
    t = np.linspace(0.0, 1.0, steps[i])[1:-1, None]
    if len(t) and (tree.query(start[i] + t * (nodes[i] - start[i]), k=1)[0]
                   < 0.5 * clearance).any():
      ok[i] = False
  return ok


def grid_nodes(train_p: np.ndarray, spacing: float, margin: float,
               offsets: np.ndarray, shift: float = 0.0) -> np.ndarray:
  """Nodes [M, 3] over the dilated footprint at local camera heights."""
  xy = train_p[:, :2]
  lo, hi = xy.min(0) - margin, xy.max(0) + margin
  xs = np.arange(lo[0] + shift * spacing, hi[0] + 1e-9, spacing)
  ys = np.arange(lo[1] + shift * spacing, hi[1] + 1e-9, spacing)
  gx, gy = np.meshgrid(xs, ys, indexing="ij")
  cand = np.stack([gx.ravel(), gy.ravel()], -1)
  dist, nearest = cKDTree(xy).query(cand, k=1)
  inside = dist <= margin
  cand, nearest = cand[inside], nearest[inside]
  z = train_p[nearest, 2]
  nodes = [np.concatenate([cand, (z + off)[:, None]], 1) for off in offsets]
  return np.concatenate(nodes) if nodes else np.zeros((0, 3))


def jitter_positions(p: np.ndarray, half_width: float, train_p: np.ndarray,
                     points: np.ndarray | None, clearance: float,
                     rng: np.random.Generator) -> np.ndarray:
  """p [N, 3] moved by uniform draws within +- half_width in x and y; a
  moved position that free_nodes refuses stays where it was. Heights are
  the node's (the local camera height changes little within a cell)."""
  moved = p.copy()
  moved[:, :2] += rng.uniform(-half_width, half_width, (len(p), 2))
  ok = free_nodes(moved, train_p, points, clearance)
  return np.where(ok[:, None], moved, p)


class NearestView:
  """(pitch, yaw, roll) of the train camera nearest a position; the tree is
  built once per scene, not once per photo."""

  def __init__(self, train_labels: np.ndarray):
    r_wc, train_p = geometry.pose_from_label(np.asarray(train_labels,
                                                        np.float64))
    self.tree = cKDTree(train_p)
    self.euler = geometry.euler_from_matrix(r_wc)

  def __call__(self, position: np.ndarray) -> np.ndarray:
    return self.euler[self.tree.query(position, k=1)[1]]


def redraw(base_pyr: np.ndarray, attempt: int, cfg: SamplerConfig,
           rng: np.random.Generator) -> np.ndarray:
  """A new (pitch, yaw, roll) for a photo that showed too little, about
  base_pyr, the orientation of the train camera nearest it (NearestView).

  The yaw window shrinks with each attempt, from the sampler's own (or +-90
  when that is all round) to 0 at the last: the capture saw the model from
  there, so the last tries look where a real frame looked. Pitch and roll
  keep the sampler's random-mode ranges about that camera's.
  """
  pitch0, yaw0, roll0 = base_pyr
  window = min(cfg.yaw_window_deg, 90.0) * (1.0 - attempt / max(1, cfg.redraws))
  yaw = yaw0 + rng.uniform(-window, window)
  pitch = pitch0 + rng.uniform(-1, 1) * cfg.pitch_range_deg * (window / 90.0)
  roll = roll0 + rng.uniform(-1, 1) * cfg.roll_range_deg * (window / 90.0)
  return np.asarray([np.clip(pitch, -90.0, 90.0), geometry.wrap_deg(yaw),
                     geometry.wrap_deg(roll)])


@dataclasses.dataclass
class Poses:
  names: list[str]
  labels: np.ndarray   # [N, 10] geometry.LABEL_COLUMNS rows
  nodes: np.ndarray    # [M, 3] the grid nodes used
  spacing: float       # grid step (scene units)


def sample(train_labels: np.ndarray, cfg: SamplerConfig, seed: int,
           points: np.ndarray | None = None, metric: bool = True
           ) -> dict[str, Poses]:
  """{"train": Poses, "testB": Poses} for a scene's train camera labels."""
  r_wc, train_p = geometry.pose_from_label(np.asarray(train_labels,
                                                      np.float64))
  if len(train_p) == 0:
    raise SamplerError("no train cameras to sample around")
  unit = metre(train_p, metric)
  margin, clearance = cfg.margin_m * unit, cfg.clearance_m * unit
  offsets = np.asarray(cfg.height_offsets_m) * unit
  train_euler = geometry.euler_from_matrix(r_wc)
  train_yaw = train_euler[:, 1]
  train_tree = cKDTree(train_p)
  # The footprint area: count the cells of a fine raster within the margin.
  fine = margin / 4.0
  area = len(grid_nodes(train_p, fine, margin, np.zeros(1))) * fine ** 2
  n_nodes = max(1, cfg.num_photos // per_node(cfg))
  spacing = np.sqrt(area * len(offsets) / n_nodes)
  out = {}
  for split, shift, count in (
      ("train", 0.0, cfg.num_photos),
      ("testB", 0.5, max(1, round(cfg.num_photos * cfg.testb_fraction)))):
    rng = np.random.default_rng([seed, 0 if split == "train" else 1])
    nodes = grid_nodes(train_p, spacing, margin, offsets, shift)
    nodes = nodes[free_nodes(nodes, train_p, points, clearance)]
    if len(nodes) == 0:
      raise SamplerError(f"{split}: every grid node is blocked by the dense "
                         f"model (margin {margin:.3g}, clearance "
                         f"{clearance:.3g} scene units)")
    if split == "train":
      # Orientations cycle over the nodes so the count is met exactly.
      k = per_node(cfg)
      node_idx = np.arange(count) % len(nodes)
      if cfg.random:
        pyr = orientations_random(cfg, 0.0, count, rng)
      else:
        sphere = orientations_fixed(cfg, 0.0)
        pyr = sphere[(np.arange(count) // len(nodes) +
                      rng.integers(0, k, len(nodes))[node_idx]) % k]
    else:
      node_idx = rng.integers(0, len(nodes), count)
      pyr = orientations_testb(cfg, count, rng)
      if not cfg.random:
        # Off the fixed yaw steps: half a step away at least a little.
        step, phase = cfg.yaw_step_deg, yaw_phase(cfg)
        frac = np.mod(pyr[:, 1] - phase, step)
        pyr[:, 1] = geometry.wrap_deg(pyr[:, 1] - frac + step / 4
                                      + frac / 2)
    if split == "train" and not cfg.random and (cfg.pitch_jitter_deg or
                                                  cfg.roll_jitter_deg):
      jitter = rng.uniform(-1.0, 1.0, (count, 2))
      pyr[:, 0] += jitter[:, 0] * cfg.pitch_jitter_deg
      pyr[:, 2] += jitter[:, 1] * cfg.roll_jitter_deg
    p = nodes[node_idx]
    if split == "train" and cfg.position_jitter:
      p = jitter_positions(p, cfg.position_jitter * spacing, train_p, points,
                           clearance, np.random.default_rng([seed, 2]))
    # Pitch and roll about the nearest train camera's, so the photos span
    # the capture's own spread: a walk pitches a few degrees, an orbit
    # 30-60 down, and a hand rolls a little (heights follow the nearest
    # camera too, in grid_nodes).
    nearest = train_euler[train_tree.query(p, k=1)[1]]
    pyr[:, 0] = np.clip(pyr[:, 0] + nearest[:, 0], -90.0, 90.0)
    pyr[:, 2] = geometry.wrap_deg(pyr[:, 2] + nearest[:, 2])
    if cfg.yaw_window_deg < 180.0:
      pyr[:, 1] = yaw_near_walk(pyr[:, 1], p, train_p, train_yaw,
                                cfg.yaw_window_deg)
    rows = geometry.label_from_pose(geometry.matrix_from_euler(pyr), p)
    names = [f"{split}_{i:07d}" for i in range(count)]
    out[split] = Poses(names, rows, nodes, float(spacing))
  return out
