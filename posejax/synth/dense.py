"""A dense textured model of a scene from its train frames, on any JAX device.

The paper rendered a dense PMVS model; pycolmap's CPU wheel has no dense
stereo, so this module builds one itself (docs/synthesis.md):

1. plane-sweep stereo per train frame against its best-overlapping
   neighbours: zero-mean NCC over a small window, the best half of the
   neighbours that see the pixel (robust to occlusion), winner-take-all
   over fronto-parallel and ground-parallel planes with a parabolic
   sub-plane refinement;
2. geometric consistency: a depth survives where it reprojects through
   enough neighbours' depth maps and back to the same pixel;
3. a mesh per frame from its filtered depth grid (enclosed holes on one
   plane filled, stereo.fill_planar), textured with the frame itself, with
   pixels that earlier frames already explain dropped so the union stays
   near the face budget; plus a fused coloured point cloud.

Texturing with the frames keeps photographic detail while the geometry stays
coarse enough to rasterize at >= 40 images/s on a 2-core llvmpipe (with
`pyrender_scene`'s spatial clusters and `cull`, which hides the clusters
outside the view). The heavy
steps (sweep, consistency) are jitted JAX, so they run unchanged on a GPU.

Steps 1 and 2 are posejax.synth.stereo; this module meshes, textures and stores.

`python -m posejax.synth.dense --scene_dir D [--preset demo]` writes
`<scene_dir>/dense/` (model.npz, textures/, points.ply, dense.json last).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import shutil
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from posejax import atomic, configlib, ply, shards
from posejax.geometry import Pinhole
from posejax.scene import labels
from posejax.synth import fusion, stereo, texturing
from posejax.synth.stereo import DenseConfig, DenseError, Views

FORMAT = "posejax-dense/1"
SURFACES = ("views", "fused")  # DenseConfig.surface


PRESETS = {
    "tiny": DenseConfig(long_side=64, num_depths=24, ground_planes=12,
                        num_sources=3,
                        check_views=4, max_faces=20_000, texture_short=128,
                        fill_px=3, max_points=50_000),
    "demo": DenseConfig(),
    "gpu": DenseConfig(),  # the gpu preset renders the demo capture's model
    "paper": DenseConfig(long_side=320, num_depths=128, ground_planes=64,
                         num_sources=6,
                         check_views=8, min_consistent=2, max_faces=300_000,
                         texture_short=768, fill_px=6),
}


# ------------------------------------------------------------------ mesh --


def drop_redundant(views: Views, depths: np.ndarray, cfg: DenseConfig,
                   progress=True, stride: int = 1) -> np.ndarray:
  """[N, H, W] bool: the pixels each view's mesh keeps.

  Views are visited richest first; a pixel whose surface an already kept
  view explains (same consistency test, one confirming view) is dropped, then
  the kept set is grown by one pixel so neighbouring patches overlap instead
  of leaving cracks.

  With stride > 1 (DenseConfig.dedupe_drawn), "explains" means what that
  view's mesh at `stride` will draw (`mesh_cover`), not its kept pixels: a
  scatter of kept pixels between which no grid quad closes draws nothing,
  and a later view that dropped the same surface left it open to the sky.
  It closes most holes (courtyard: 1.6 % to 0.5 % of a photo in enclosed
  holes, with planar filling), but the overlapping patches it keeps cost
  stadium GoogLePose-dagger position in every seed tried, so it is off by
  default (docs/synthesis.md, docs/training.md).
  """
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  n = len(views.names)
  order = np.argsort(-(depths > 0).reshape(n, -1).sum(1))
  keep = np.zeros(depths.shape, bool)
  kept_depth = np.zeros_like(depths)
  m = min(cfg.check_views, n)
  done = []
  for i in tqdm(order, desc="dedupe", disable=not progress):
    valid = depths[i] > 0
    if done:
      d = np.linalg.norm(views.p[done] - views.p[i], axis=1)
      cos = views.r_wc[done][:, :, 2] @ views.r_wc[i][:, 2]
      near = [done[k] for k in np.argsort(d - 1e3 * (cos > 0))[:m]]
      rt = [stereo.relative(views.r_wc, views.p, i, j) for j in near]
      pad = m - len(near)
      rots = np.stack([r for r, _ in rt] + [np.eye(3)] * pad)
      trans = np.stack([t for _, t in rt] + [np.zeros(3)] * pad)
      dj = np.concatenate([kept_depth[near],
                           np.zeros((pad,) + depths.shape[1:], np.float32)])
      seen = np.asarray(stereo.consistent_count(
          jnp.asarray(depths[i]), jnp.asarray(dj),
          jnp.asarray(rots, jnp.float32), jnp.asarray(trans, jnp.float32),
          cam=views.cam, reproj_px=2.0 * cfg.reproj_px,
          rel_depth=3.0 * cfg.rel_depth)) > 0
      # Opening first: a scatter of single "new" pixels is stereo noise on a
      # surface already owned, and would texture it in confetti.
      own = _grow(~_grow(~(valid & ~seen), 1), 1 + 2)
      keep[i] = own & valid
    else:
      keep[i] = valid
    kept_depth[i] = np.where(mesh_cover(keep[i], stride), depths[i], 0.0)
    done.append(int(i))
  return keep


def mesh_cover(keep: np.ndarray, stride: int) -> np.ndarray:
  """[H, W] bool: the pixels a view's grid mesh at `stride` draws (those
  inside a grid quad whose four corners are kept; depth jumps ignored)."""
  if stride <= 1:
    return keep
  h, w = keep.shape
  k = keep[::stride, ::stride]
  quad = k[:-1, :-1] & k[1:, :-1] & k[:-1, 1:] & k[1:, 1:]
  drawn = np.kron(quad, np.ones((stride, stride), bool))[:h, :w]
  out = np.zeros_like(keep)
  out[:drawn.shape[0], :drawn.shape[1]] = drawn
  return out


def _grow(mask: np.ndarray, steps: int) -> np.ndarray:
  """Binary dilation by `steps` pixels (4-neighbourhood)."""
  out = mask.copy()
  for _ in range(steps):
    m = out.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
  return out


def grid_mesh(depth, keep, cam: Pinhole, r_wc, p, stride: int,
              max_jump: float):
  """A view's depth grid as triangles: (vertices [V, 3], uv [V, 2], faces).

  One vertex per stride-th pixel centre; a quad's two triangles are dropped
  where the depth jumps by more than max_jump (relative): that is an
  occlusion edge, not a surface. Winding is counter-clockwise on screen, so
  back faces (the far side of a surface) are culled.
  """
  ys = np.arange(0, cam.height, stride)
  xs = np.arange(0, cam.width, stride)
  d = depth[np.ix_(ys, xs)]
  ok = keep[np.ix_(ys, xs)] & (d > 0)
  u, v = np.meshgrid(xs + 0.5, ys + 0.5)
  idx = np.full(d.shape, -1, np.int64)
  idx[ok] = np.arange(ok.sum())
  x_c = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy,
                  np.ones_like(u)], -1)[ok] * d[ok][:, None]
  verts = x_c @ r_wc.T + p
  uv = np.stack([u[ok] / cam.width, 1.0 - v[ok] / cam.height], -1)
  a, b = idx[:-1, :-1], idx[:-1, 1:]
  c, e = idx[1:, :-1], idx[1:, 1:]
  da, db, dc, de = d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:]
  faces = []
  for (i0, i1, i2), (d0, d1, d2) in (((a, c, b), (da, dc, db)),
                                     ((b, c, e), (db, dc, de))):
    good = (i0 >= 0) & (i1 >= 0) & (i2 >= 0)
    dmax = np.maximum(np.maximum(d0, d1), d2)
    dmin = np.minimum(np.minimum(d0, d1), d2)
    good &= dmax < dmin * (1.0 + max_jump)
    faces.append(np.stack([i0[good], i1[good], i2[good]], -1))
  return (verts.astype(np.float32), uv.astype(np.float32),
          np.concatenate(faces).astype(np.int32))


def _count_faces(keep, stride):
  k = keep[:, ::stride, ::stride]
  quads = k[:, :-1, :-1] & k[:, 1:, :-1] & k[:, :-1, 1:] & k[:, 1:, 1:]
  return 2 * int(quads.sum())


def mesh_stride(keep, cfg: DenseConfig, least: int = 1) -> int:
  """The finest grid stride (>= least) whose meshes fit cfg.max_faces."""
  stride = least
  while _count_faces(keep, stride) > cfg.max_faces and stride < 16:
    stride += 1
  return stride


def mesh_views(views: Views, depths, keep, cfg: DenseConfig, least: int = 1):
  """Per-view meshes under the face budget: list of (verts, uv, faces)."""
  stride = mesh_stride(keep, cfg, least)
  # Slanted ground seen at a grazing angle needs slack (stadium coverage
  # 0.84 -> 0.91); too much lets triangles bridge occlusion edges (fox:
  # 2.4 dB lower PSNR). docs/synthesis.md has both measurements.
  max_jump = cfg.jump_base + cfg.jump_per_stride * stride
  meshes = [grid_mesh(depths[i], keep[i], views.cam, views.r_wc[i],
                      views.p[i], stride, max_jump)
            for i in range(len(views.names))]
  return meshes, stride


# ----------------------------------------------------------- model files --


def read_points(path) -> tuple[np.ndarray, np.ndarray]:
  """A PLY point cloud -> (xyz float64 [N, 3], rgb uint8 [N, 3])."""
  try:
    xyz, rgb = ply.read(path)
  except ply.PlyError as e:
    raise DenseError(str(e)) from None
  return xyz.astype(np.float64), rgb


def pack(meshes) -> dict:
  """Per-view (vertices, uv, faces) concatenated as DenseModel stores them."""
  return {"vertices": np.concatenate([m[0] for m in meshes]),
          "uv": np.concatenate([m[1] for m in meshes]),
          "faces": np.concatenate([m[2] for m in meshes]),
          "vert_start": np.cumsum([0] + [len(m[0]) for m in meshes]),
          "face_start": np.cumsum([0] + [len(m[2]) for m in meshes])}


@dataclasses.dataclass
class DenseModel:
  """The fused model: textured per-view meshes and a coloured cloud."""
  root: pathlib.Path
  names: list[str]
  vertices: np.ndarray   # [V, 3] float32, world frame
  uv: np.ndarray         # [V, 2]
  faces: np.ndarray      # [F, 3] int32, indices into the view's own vertices
  vert_start: np.ndarray  # [N + 1]
  face_start: np.ndarray  # [N + 1]
  points: np.ndarray     # [P, 3] fused cloud
  colors: np.ndarray     # [P, 3] uint8
  meta: dict
  # The fused surface (surface "fused"): its vertices, faces, per-face
  # ranking of texturing views, and the views' poses; empty otherwise.
  surface: dict = dataclasses.field(default_factory=dict)

  @property
  def num_faces(self) -> int:
    return int(self.face_start[-1])

  def leave_out(self, name: str) -> "DenseModel":
    """The model without frame `name`'s texture, for a leave-one-out
    fidelity check at that frame's own pose.

    A fused surface is re-textured by each face's next-ranked view; per-view
    meshes lose the frame's whole mesh (its geometry came from it too).
    """
    if name not in self.names:
      raise DenseError(f"{self.root}: no train frame {name!r} in the model")
    k = self.names.index(name)
    if self.surface:
      cam = Pinhole(**self.meta["working_camera"])
      owner = texturing.owners(self.surface["surface_views"], leave_out=k)
      meshes = texturing.per_view_meshes(
          self.surface["surface_vertices"],
          self.surface["surface_faces"].astype(np.int64), owner, cam,
          self.surface["view_r_wc"], self.surface["view_p"])
      packed = pack(meshes)
    else:
      keep = np.ones(self.num_faces, bool)
      keep[self.face_start[k]:self.face_start[k + 1]] = False
      counts = np.diff(self.face_start)
      counts[k] = 0
      packed = {"vertices": self.vertices, "uv": self.uv,
                "faces": self.faces[keep],
                "vert_start": self.vert_start,
                "face_start": np.cumsum(np.r_[0, counts])}
    return dataclasses.replace(self, **packed)

  def texture(self, i: int) -> np.ndarray:
    path = atomic.inside(self.root / "textures", str(self.names[i]),
                         self.root / "model.npz", ".jpg", DenseError)
    return np.asarray(Image.open(path).convert("RGB"))

  def atlas(self, max_side: int = 4096):
    """Textures packed into pages: ([page images], per-view (page, u0, v0,
    du, dv) in GL texture coordinates).

    One primitive per page instead of one per frame: pyrender's per-draw
    Python overhead (~1 ms a primitive) otherwise outweighs rasterizing.
    """
    th, tw = self.texture(0).shape[:2]
    cols, rows = max(1, max_side // tw), max(1, max_side // th)
    per_page = cols * rows
    n = len(self.names)
    pages, place = [], []
    for start in range(0, n, per_page):
      count = min(per_page, n - start)
      pc, pr = min(cols, count), -(-count // cols)
      page = np.zeros((pr * th, pc * tw, 3), np.uint8)
      for k in range(count):
        r, c = divmod(k, cols)
        tex = self.texture(start + k)
        if tex.shape[:2] != (th, tw):
          raise DenseError(f"{self.root}/textures: {self.names[start + k]} is "
                           f"{tex.shape[1]}x{tex.shape[0]}, not {tw}x{th}")
        page[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = tex
        # GL's v runs up from the page's last row.
        place.append((len(pages), c * tw / page.shape[1],
                      1.0 - (r + 1) * th / page.shape[0],
                      tw / page.shape[1], th / page.shape[0]))
      pages.append(page)
    return pages, place

  def pyrender_scene(self, faces_per_cluster: int = 6000):
    """A pyrender.Scene of the model, cut into spatial clusters for `cull`.

    Faces are grouped by k-means on their centroids (one pyrender Mesh per
    cluster, one primitive per atlas page it touches); `cull` hides the
    clusters outside a camera's frustum, so llvmpipe never transforms
    geometry behind the camera.
    """
    import pyrender  # pylint: disable=g-import-not-at-top
    from scipy.spatial import cKDTree  # pylint: disable=g-import-not-at-top
    pages, place = self.atlas()
    uv = np.zeros_like(self.uv)
    face_page = np.zeros(self.num_faces, np.int32)
    faces = np.zeros_like(self.faces)
    for i, (page, u0, v0, du, dv) in enumerate(place):
      f0, f1 = self.face_start[i], self.face_start[i + 1]
      v_0, v_1 = self.vert_start[i], self.vert_start[i + 1]
      uv[v_0:v_1] = self.uv[v_0:v_1] * [du, dv] + [u0, v0]
      faces[f0:f1] = self.faces[f0:f1] + v_0
      face_page[f0:f1] = page
    if not len(faces):
      raise DenseError(f"{self.root}: the dense model has no faces")
    centre = self.vertices[faces].mean(1)
    k = int(np.clip(len(faces) // faces_per_cluster, 1, 24))
    rng = np.random.default_rng(0)
    means = centre[rng.choice(len(centre), k, replace=False)]
    for _ in range(8):
      label = cKDTree(means).query(centre)[1]
      for c in range(k):
        if (label == c).any():
          means[c] = centre[label == c].mean(0)
    textures = [pyrender.Texture(source=p, source_channels="RGB")
                for p in pages]
    materials = [pyrender.MetallicRoughnessMaterial(
        baseColorTexture=t, metallicFactor=0.0, doubleSided=False)
                 for t in textures]
    scene = pyrender.Scene(ambient_light=(1.0, 1.0, 1.0))
    clusters = []
    for c in range(k):
      prims, corners = [], []
      for page in range(len(pages)):
        sel = faces[(label == c) & (face_page == page)]
        if not len(sel):
          continue
        # Only vertices a face uses: llvmpipe transforms every vertex sent.
        used, local = np.unique(sel, return_inverse=True)
        prims.append(pyrender.Primitive(
            positions=self.vertices[used], texcoord_0=uv[used],
            indices=local.reshape(-1, 3).astype(np.int32),
            material=materials[page]))
        corners.append(self.vertices[used])
      if prims:
        pts = np.concatenate(corners)
        lo, hi = pts.min(0), pts.max(0)
        box = np.array([[x, y, z] for x in (lo[0], hi[0])
                        for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        mesh = pyrender.Mesh(prims)
        scene.add(mesh)
        clusters.append((mesh, box))
    scene.posejax_clusters = clusters
    return scene


def cull(scene, cam: Pinhole, r_wc, p) -> int:
  """Hides the clusters of a DenseModel scene outside the camera's frustum.

  Returns how many stay visible. A no-op on other scenes. Conservative: a
  box is hidden only when all 8 corners are beyond one frustum plane.
  """
  clusters = getattr(scene, "posejax_clusters", None)
  if not clusters:
    return -1
  r_wc, p = np.asarray(r_wc), np.asarray(p)
  boxes = np.stack([b for _, b in clusters])  # [K, 8, 3]
  x = (boxes - p) @ r_wc  # camera coordinates
  z = x[..., 2]
  lo_u, hi_u = -cam.cx / cam.fx, (cam.width - cam.cx) / cam.fx
  lo_v, hi_v = -cam.cy / cam.fy, (cam.height - cam.cy) / cam.fy
  outside = ((z <= 0).all(1)
             | (x[..., 0] < lo_u * z).all(1) | (x[..., 0] > hi_u * z).all(1)
             | (x[..., 1] < lo_v * z).all(1) | (x[..., 1] > hi_v * z).all(1))
  for (mesh, _), out in zip(clusters, outside):
    mesh.is_visible = not out
  return int((~outside).sum())


def dense_dir(scene_dir) -> pathlib.Path:
  return pathlib.Path(scene_dir) / "dense"


def is_built(scene_dir) -> bool:
  return (dense_dir(scene_dir) / "dense.json").exists()


def load(scene_dir) -> DenseModel:
  root = dense_dir(scene_dir)
  meta_path = root / "dense.json"
  if not meta_path.exists():
    raise DenseError(f"{meta_path}: no complete dense model (run "
                     f"python -m posejax.synth.dense --scene_dir {scene_dir})")
  try:
    meta = atomic.checked(json.loads(meta_path.read_text()), meta_path,
                          DenseError)
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise DenseError(f"{meta_path}: not valid JSON ({e}); rebuild it with "
                     "python -m posejax.synth.dense") from None
  for name, want in meta.get("files_sha256", {}).items():
    if shards.file_sha256(root / name) != want:
      raise DenseError(f"{root / name}: its checksum differs from the one "
                       f"{meta_path.name} recorded (corrupt); rebuild the "
                       "dense model (delete the dense/ folder and rerun "
                       "synthesize)")
  if meta.get("format") != FORMAT:
    raise DenseError(f"{meta_path}: format {meta.get('format')!r}, expected "
                     f"{FORMAT!r}")
  with np.load(root / "model.npz") as z:
    arrays = {k: z[k] for k in z.files}
  xyz, rgb = read_points(root / "points.ply")
  surface = {k: arrays[k] for k in ("surface_vertices", "surface_faces",
                                     "surface_views", "view_r_wc", "view_p")
             if k in arrays}
  if "surface_views" not in surface:
    surface = {}
  return DenseModel(root, [str(n) for n in arrays["names"]],
                    arrays["vertices"], arrays["uv"], arrays["faces"],
                    arrays["vert_start"], arrays["face_start"], xyz, rgb, meta,
                    surface)


def _view_meshes(views: Views, depths, cfg: DenseConfig, progress):
  """(keep, per-view meshes, stride) of the "views" surface."""
  # With dedupe_drawn the dedupe depends on the stride and the stride on
  # the dedupe: the pixel-level pass finds a stride; dedupe against what
  # meshes at it draw keeps more pixels, which may need a coarser one
  # (stadium: 3, then 4, then stable).
  keep = drop_redundant(views, depths, cfg, progress)
  stride = mesh_stride(keep, cfg)
  if cfg.dedupe_drawn:
    for _ in range(3):
      keep = drop_redundant(views, depths, cfg, progress, stride)
      coarser = mesh_stride(keep, cfg, least=stride)
      if coarser == stride:
        break
      stride = coarser
  meshes, stride = mesh_views(views, depths, keep, cfg, least=stride)
  return keep, meshes, stride


def build(scene_dir, cfg: DenseConfig, progress=True) -> DenseModel:
  """Builds <scene_dir>/dense/ from the train frames; returns the model.

  Written into a folder of this process (dense.tmp-<pid>-...) and renamed,
  so an interrupted build leaves nothing that looks complete.
  """
  scene_dir = pathlib.Path(scene_dir)
  if cfg.surface not in SURFACES:
    raise DenseError(f"surface {cfg.surface!r}: use one of {SURFACES}")
  t0 = time.perf_counter()
  views = stereo.load_views(scene_dir, cfg.long_side)
  points = None
  if (scene_dir / "points.ply").exists():
    points = read_points(scene_dir / "points.ply")[0]
  t_load = time.perf_counter()
  raw, filtered = stereo.stereo_depths(views, cfg, points, progress)
  t_stereo = time.perf_counter()
  filled = np.stack([stereo.fill_holes(stereo.median3(d), cfg.fill_px)
                     for d in filtered])
  depths = np.stack([stereo.fill_planar(d, cfg.plane_fill_tol,
                                        cfg.plane_fill_max) for d in filled])
  fused, surface = None, {}
  if cfg.surface == "fused":
    # One surface for all views: nothing to dedupe, no grid stride.
    meshes, surface, fused = fusion.fused_meshes(views, depths, cfg, progress)
    keep, stride = np.zeros(depths.shape, bool), 0
  else:
    keep, meshes, stride = _view_meshes(views, depths, cfg, progress)
  t_mesh = time.perf_counter()

  tmp = atomic.tmp_path(scene_dir / "dense")
  (tmp / "textures").mkdir(parents=True)
  for name, path in zip(views.names, views.frame_paths):
    im = Image.fromarray(stereo.read_frame(path, views.remap))
    s = cfg.texture_short / min(im.size)
    if s < 1:
      im = im.resize((round(im.width * s), round(im.height * s)),
                     Image.Resampling.LANCZOS)
    im.save(atomic.inside(tmp / "textures", name,
                          scene_dir / "labels" / "train.csv", ".jpg",
                          DenseError), quality=92)
  packed = pack(meshes)
  vert_start, face_start = packed["vert_start"], packed["face_start"]
  np.savez(tmp / "model.npz", names=np.asarray(views.names, str),
           view_r_wc=views.r_wc, view_p=views.p, **packed, **surface)
  # The fused cloud: every consistent pixel, coloured by its frame.
  cam = views.cam
  xyz, rgb = [], []
  for i in range(len(views.names)):
    ok = filtered[i] > 0
    v, u = np.nonzero(ok)
    ray = np.stack([(u + 0.5 - cam.cx) / cam.fx, (v + 0.5 - cam.cy) / cam.fy,
                    np.ones(len(u))], -1) * filtered[i][ok][:, None]
    xyz.append(ray @ views.r_wc[i].T + views.p[i])
    rgb.append(views.rgb[i][ok])
  xyz, rgb = np.concatenate(xyz), np.concatenate(rgb)
  if len(xyz) > cfg.max_points:
    pick = np.random.default_rng(0).choice(len(xyz), cfg.max_points,
                                           replace=False)
    xyz, rgb = xyz[pick], rgb[pick]
  if len(xyz) == 0:
    shutil.rmtree(tmp)
    raise DenseError(f"{scene_dir}: no depth survived the consistency check "
                     "(too few overlapping frames, or wrong poses?)")
  ply.write(tmp / "points.ply", xyz, rgb)
  t_end = time.perf_counter()
  n_px = raw[0].size * len(raw)
  meta = {
      "format": FORMAT, "config": dataclasses.asdict(cfg),
      "working_camera": cam.to_dict(), "mesh_stride": stride,
      "counts": {"views": len(views.names), "faces": int(face_start[-1]),
                 "vertices": int(vert_start[-1]), "points": int(len(xyz))},
      "depth_fraction": {"raw": float((raw > 0).sum() / n_px),
                         "consistent": float((filtered > 0).sum() / n_px),
                         "filled": float((filled > 0).sum() / n_px),
                         "plane_filled": float((depths > 0).sum() / n_px),
                         "meshed": float(keep.sum() / n_px)},
      "fused": fused,
      "sparse_points_used": points is not None,
      "timings_s": {"load": t_load - t0, "stereo": t_stereo - t_load,
                    "mesh": t_mesh - t_stereo, "write": t_end - t_mesh},
      "device": str(jax.devices()[0]),
  }
  # np.load takes a flipped byte in model.npz as a wrong vertex: the
  # arrays' checksums are recorded with the model and checked at load.
  meta["files_sha256"] = {f: shards.file_sha256(tmp / f)
                          for f in ("model.npz", "points.ply")}
  (tmp / "dense.json").write_text(json.dumps(atomic.with_checksum(meta),
                                             indent=2))
  final = dense_dir(scene_dir)
  if final.exists():
    shutil.rmtree(final)
  tmp.rename(final)
  return load(scene_dir)


def ensure(scene_dir, preset: str, progress=True) -> DenseModel:
  """The scene's dense model, built with the preset's settings if absent.

  Under a lock: `synthesize --shard i/n` starts n processes over one scene,
  and only the first should build (the others wait and load it).
  """
  if is_built(scene_dir):
    return load(scene_dir)
  with atomic.locked(pathlib.Path(scene_dir) / "dense.lock"):
    if is_built(scene_dir):
      return load(scene_dir)
    for stale in pathlib.Path(scene_dir).glob("dense.tmp-*"):
      if atomic.owner_gone(stale):  # a build killed earlier
        shutil.rmtree(stale, ignore_errors=True)
    return build(scene_dir, PRESETS[preset], progress)


def override(cfg: DenseConfig, settings: list[str]) -> DenseConfig:
  """cfg with KEY=VALUE settings applied (`--set plane_fill_tol=0`), each
  value parsed to its field's type by configlib.parse_value."""
  fields = {f.name for f in dataclasses.fields(DenseConfig)}
  changes = {}
  for item in settings:
    key, sep, value = item.partition("=")
    if not sep or key not in fields:
      raise DenseError(f"--set {item!r}: use KEY=VALUE with KEY one of "
                       f"{sorted(fields)}")
    try:
      changes[key] = configlib.parse_value(value, getattr(cfg, key),
                                           f"--set {item!r}")
    except configlib.ConfigError as e:
      raise DenseError(str(e)) from None
  return dataclasses.replace(cfg, **changes)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="python -m posejax.synth.dense",
                                   description=__doc__.splitlines()[0])
  parser.add_argument("--scene_dir", required=True)
  parser.add_argument("--preset", default="demo", choices=sorted(PRESETS))
  parser.add_argument("--force", action="store_true",
                      help="rebuild even if dense/ is complete")
  parser.add_argument("--set", action="append", default=[], metavar="K=V",
                      help="override a DenseConfig field of the preset "
                           "(repeatable), e.g. --set dedupe_drawn=true")
  args = parser.parse_args(argv)
  try:
    cfg = override(PRESETS[args.preset], args.set)
    if args.force or not is_built(args.scene_dir):
      model = build(args.scene_dir, cfg)
    else:
      model = load(args.scene_dir)
  except (DenseError, labels.LabelsError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  print(json.dumps({k: model.meta[k] for k in
                    ("counts", "depth_fraction", "timings_s", "mesh_stride")},
                   indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
