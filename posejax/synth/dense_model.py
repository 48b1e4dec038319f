"""The dense model as it is stored and drawn: `DenseModel` and `cull`.

posejax.synth.dense builds and loads it; this module holds what a built
model is (textured per-view meshes in one packed layout, a coloured cloud,
and for the "fused" surface the ranking of views that texture each face),
how a frame is left out of it for a fidelity check, and how it becomes a
pyrender scene whose spatial clusters `cull` hides outside a view.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
from PIL import Image

from posejax import atomic
from posejax.camera import Pinhole
from posejax.synth import texturing
from posejax.synth.dense_config import DenseError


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
