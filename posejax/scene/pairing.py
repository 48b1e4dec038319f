"""Which image pairs SfM matches, so that matching grows linearly.

Matching every pair of n images costs n(n-1)/2 pairs: 8,256 for 129
photos, 500k for 1,000 (hours on 2 cores). `select` picks instead, with
`method` "auto":

- every pair when there are at most `exhaustive_max` train frames, or on
  request ("exhaustive");
- "poses" when poses come with the capture (a transforms.json): each
  image with its `k` nearest by position and viewing direction;
- "sequential" when the frames are a sequence (a video, or file names
  that are one prefix and a number, `is_sequence`): each frame with the
  next `overlap`;
- "retrieval" otherwise: each image with its `k` most similar by a global
  descriptor pooled from its own SIFT features (`vlad`). No vocabulary tree
  or network weights can be downloaded, so the vocabulary is clustered
  from the capture itself.

Loop closure, beside poses or a sequence: the keyframes (every
`loop_every`-th train frame) are matched all against all while there are
at most LOOP_ALL_MAX of them, and beyond that each with its `loop_k` most
similar keyframes by the same descriptor (a walk that comes back to its
start closes there). Each test frame is matched
against its `2 * overlap` nearest train frames: by time in a sequence, by
pose, or by descriptor; a test frame that is not part of the capture (a
second capture's query, with no place in its order and no pose) always by
descriptor. Every method but "exhaustive" gives O(n) pairs.
"""

from __future__ import annotations

import re

import numpy as np

# Up to this many keyframes the loop closure matches all their pairs (435
# at most); beyond, each keyframe its loop_k most similar.
LOOP_ALL_MAX = 30
METHODS = ("auto", "exhaustive", "sequential", "poses", "retrieval")
_NUMBERED = re.compile(r"^(.*?)(\d+)(\D*)$")


class PairingError(ValueError):
  """The method cannot run on this capture; the message says why."""


def is_sequence(names: list[str]) -> bool:
  """Whether names are one prefix and suffix around distinct numbers
  (frame_000012, IMG_0412.JPG): a camera's own numbering is its order."""
  if len(names) < 2:
    return False
  parts = [_NUMBERED.match(n) for n in names]
  if not all(parts):
    return False
  if len({(m.group(1), m.group(3)) for m in parts}) != 1:
    return False
  numbers = [int(m.group(2)) for m in parts]
  return len(set(numbers)) == len(numbers)


def sequence_order(names: list[str]) -> list[str]:
  """names sorted by their number (is_sequence), else as given."""
  if not is_sequence(names):
    return list(names)
  return sorted(names, key=lambda n: int(_NUMBERED.match(n).group(2)))


def _pairs(a: list[str], b_lists) -> set[tuple[str, str]]:
  """Unordered pairs (a[i], b) for b in b_lists[i], self-pairs dropped."""
  out = set()
  for x, others in zip(a, b_lists):
    out |= {tuple(sorted((x, y))) for y in others if y != x}
  return out


def sequential(order: list[str], overlap: int) -> set[tuple[str, str]]:
  return {(order[i], order[j]) for i in range(len(order))
          for j in range(i + 1, min(len(order), i + overlap + 1))}


def pose_distance(centers: np.ndarray, directions: np.ndarray) -> np.ndarray:
  """[N, N] distance between cameras: the centre distance in units of the
  median spacing between neighbouring cameras, plus the angle between the
  viewing directions in radians times 4 (two cameras a spacing apart
  looking the same way are as near as two at one place 15 deg apart)."""
  from scipy.spatial import cKDTree  # pylint: disable=g-import-not-at-top
  centers = np.asarray(centers, np.float64)
  directions = np.asarray(directions, np.float64)
  spacing = 1.0
  if len(centers) > 1:  # k=2: the nearest camera other than itself
    spacing = float(np.median(cKDTree(centers).query(centers, k=2)[0][:, 1]))
    spacing = spacing if np.isfinite(spacing) and spacing > 0 else 1.0
  dist = np.linalg.norm(centers[:, None] - centers[None], axis=-1) / spacing
  cos = np.clip(directions @ directions.T, -1.0, 1.0)
  return dist + 4.0 * np.arccos(cos)


def nearest(distance: np.ndarray, k: int, exclude_self: bool) -> np.ndarray:
  """[N, k] indices of the k smallest of each row of distance."""
  d = np.array(distance, np.float64)
  if exclude_self:
    np.fill_diagonal(d, np.inf)
  k = max(0, min(k, d.shape[1] - (1 if exclude_self else 0)))
  return np.argsort(d, axis=1, kind="stable")[:, :k]


def vlad(descriptors: list[np.ndarray], clusters: int = 32, seed: int = 0,
         sample: int = 50_000) -> np.ndarray:
  """[N, clusters * 128] global descriptors of N images from their SIFT
  descriptors ([n_i, 128] uint8 each): VLAD (Jegou 2010) on RootSIFT,
  with a vocabulary k-means-clustered from a sample of the capture's own
  descriptors, intra-normalized, power-law and L2 normalized, so a dot
  product is a similarity in [-1, 1]."""
  from scipy.cluster import vq  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  root = []
  for d in descriptors:
    d = np.asarray(d, np.float32).reshape(-1, 128)
    d = np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))
    root.append(d)
  pool = np.concatenate([d for d in root if len(d)] or [np.zeros((0, 128))])
  if len(pool) < clusters:
    raise PairingError(f"{len(pool)} SIFT features in all: too few for a "
                       f"{clusters}-word vocabulary (textureless images?)")
  if len(pool) > sample:
    pool = pool[rng.choice(len(pool), sample, replace=False)]
  centroids, _ = vq.kmeans2(pool, clusters, iter=10, minit="++", seed=rng)
  out = np.zeros((len(root), clusters, 128), np.float32)
  for i, d in enumerate(root):
    if not len(d):
      continue
    words, _ = vq.vq(d, centroids)
    np.add.at(out[i], words, d - centroids[words])
  out /= np.maximum(np.linalg.norm(out, axis=2, keepdims=True), 1e-12)
  out = np.sign(out) * np.sqrt(np.abs(out))
  out = out.reshape(len(root), -1)
  return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def choose(n_train: int, method: str, ordered: bool, has_poses: bool,
           exhaustive_max: int) -> str:
  """The method "auto" stands for (or method itself)."""
  if method not in METHODS:
    raise PairingError(f"matching {method!r}: use one of {', '.join(METHODS)}")
  if method != "auto":
    return method
  if n_train <= exhaustive_max:
    return "exhaustive"
  if has_poses:
    return "poses"
  return "sequential" if ordered else "retrieval"


def select(train: list[str], test: list[str], order: list[str], method: str,
           overlap: int = 8, k: int = 12, loop_every: int = 10,
           loop_k: int = 5, poses: dict | None = None,
           descriptors=None) -> list[tuple[str, str]]:
  """Sorted pairs to match (method as `choose` resolved it).

  order: all names in capture order (for "sequential"). poses: {name:
  (R_WC [3, 3], centre [3])} for every train and test name ("poses").
  descriptors: a callable giving {name: global descriptor} for the names
  it is given, called only when a method or the loop closure needs it.
  """
  pairs: set[tuple[str, str]] = set()
  known = (set(order) if method == "sequential" else
           set(poses or {}) if method == "poses" else set(test))
  outside = [t for t in test if t not in known]
  if outside:
    test = [t for t in test if t in known]
    if descriptors is None:
      raise PairingError(f"{len(outside)} test frames outside the capture "
                         f"(e.g. {outside[0]}): matching needs the images' "
                         "descriptors")
    table = descriptors(list(train) + outside)
    gt = np.stack([table[n] for n in train])
    gq = np.stack([table[n] for n in outside])
    for q, row in zip(outside, nearest(-(gq @ gt.T), 2 * overlap, False)):
      pairs |= {tuple(sorted((q, train[j]))) for j in row}
  if method == "exhaustive":
    pairs |= {(a, b) for i, a in enumerate(train) for b in train[i + 1:]}
    pairs |= {(t, a) for t in test for a in train}
    return sorted(tuple(sorted(p)) for p in pairs)
  names = list(train) + list(test)
  keys = np.arange(0, len(train), max(1, loop_every))
  retrieve_loops = method != "retrieval" and loop_k > 0 and len(keys) > LOOP_ALL_MAX
  glob = None
  if method == "retrieval" or retrieve_loops:
    if descriptors is None:
      raise PairingError(f"matching {method}: needs the images' descriptors")
    table = descriptors(names)
    glob = np.stack([table[n] for n in names])
  gt, gq = (glob[:len(train)], glob[len(train):]) if glob is not None else (
      None, None)
  if method == "sequential":
    rank = {n: i for i, n in enumerate(order)}
    seq = sorted(train, key=rank.__getitem__)
    pairs |= sequential(seq, overlap)
    pos = np.array([rank[t] for t in train])
    near_test = [np.argsort(np.abs(pos - rank[q]), kind="stable")[:2 * overlap]
                 for q in test]
  elif method == "poses":
    missing = [n for n in names if n not in (poses or {})]
    if missing:
      raise PairingError(f"matching poses: no pose for {len(missing)} of "
                         f"{len(names)} images (e.g. {missing[0]})")
    centers = np.stack([poses[n][1] for n in names])
    directions = np.stack([np.asarray(poses[n][0])[:, 2] for n in names])
    d = pose_distance(centers, directions)
    idx = nearest(d[:len(train), :len(train)], k, exclude_self=True)
    pairs |= _pairs(train, [[train[j] for j in row] for row in idx])
    near_test = list(nearest(d[len(train):, :len(train)], 2 * overlap, False))
  elif method == "retrieval":
    idx = nearest(-(gt @ gt.T), k, exclude_self=True)
    pairs |= _pairs(train, [[train[j] for j in row] for row in idx])
    near_test = list(nearest(-(gq @ gt.T), 2 * overlap, False))
  else:
    raise PairingError(f"matching {method!r}: use one of {', '.join(METHODS)}")
  if method != "retrieval" and loop_k > 0:
    key_names = [train[i] for i in keys]
    if not retrieve_loops:  # few keyframes: all their pairs, as few as that
      pairs |= {(a, b) for i, a in enumerate(key_names)
                for b in key_names[i + 1:]}
    else:
      gk = gt[keys]
      idx = nearest(-(gk @ gk.T), loop_k, exclude_self=True)
      pairs |= _pairs(key_names, [[key_names[j] for j in row] for row in idx])
  for q, row in zip(test, near_test):
    pairs |= {tuple(sorted((q, train[j]))) for j in row}
  return sorted(pairs)
