"""Illumination variants as physical lighting of the scene, not image filters.

Each variant sets the sun (direction, colour, intensity), a sky fill light
from the zenith, the ambient term and the sky dome's colours and clouds;
every surface is then shaded by its normal (Lambert). So at dusk walls
facing the low western sun are lit orange while the others fall into a dim
blue sky light, which no per-image colour transform can reproduce. Not
modelled: cast shadows and specular highlights.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from posejax.scene.procedural import shapes
from posejax.scene.procedural import textures as tx


@dataclasses.dataclass(frozen=True)
class Lighting:
  name: str
  sun_elevation_deg: float
  sun_azimuth_deg: float       # compass: 0 = +y (north), 90 = +x (east)
  sun_color: tuple[float, float, float]
  sun_intensity: float
  sky_fill: tuple[float, float, float]  # hemispherical sky light, linear RGB
  ambient: tuple[float, float, float]   # light from all around, linear RGB
  sky: dict                    # textures.sky colours and cloud cover


# The sun stands in the north at noon (a southern-hemisphere site): the
# faces the short walks look at face north, so noon lights them directly and
# differs clearly from overcast; the dusk sun is low in the west-south-west.
LIGHTINGS = {
    "noon": Lighting(
        "noon", 60.0, 340.0, (1.0, 0.96, 0.88), 0.68, (0.30, 0.34, 0.42),
        (0.12, 0.12, 0.13),
        dict(zenith=(70, 120, 200), horizon=(175, 205, 235), ground=(120, 125, 110),
             cloud=(250, 250, 252), clouds=0.35, far=(120, 135, 150))),
    "overcast": Lighting(
        "overcast", 70.0, 330.0, (0.9, 0.92, 0.95), 0.06, (0.50, 0.51, 0.54),
        (0.16, 0.16, 0.17),
        dict(zenith=(150, 155, 162), horizon=(190, 192, 195), ground=(105, 108, 100),
             cloud=(170, 172, 178), clouds=1.0, far=(140, 144, 150))),
    "dusk": Lighting(
        "dusk", 7.0, 255.0, (1.0, 0.50, 0.24), 0.9, (0.12, 0.08, 0.09),
        (0.045, 0.035, 0.04),
        dict(zenith=(35, 45, 95), horizon=(235, 135, 70), ground=(55, 45, 45),
             cloud=(200, 110, 90), clouds=0.45, far=(60, 45, 60))),
}


def get(name: str) -> Lighting:
  if name not in LIGHTINGS:
    raise ValueError(f"unknown lighting {name!r}; choose from {sorted(LIGHTINGS)}")
  return LIGHTINGS[name]


def sun_direction(lighting: Lighting) -> np.ndarray:
  """Unit vector pointing from the scene towards the sun."""
  el, az = np.deg2rad(lighting.sun_elevation_deg), np.deg2rad(lighting.sun_azimuth_deg)
  return np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])


def dome(sky_img: np.ndarray, radius: float, rings: int = 24,
         segments: int = 48) -> shapes.Part:
  """Inward-facing UV sphere with an equirectangular, emissive sky."""
  el = np.linspace(np.pi / 2, -np.pi / 2, rings + 1)
  az = np.linspace(0, 2 * np.pi, segments + 1)
  E, A = np.meshgrid(el, az, indexing="ij")  # pylint: disable=invalid-name
  pos = radius * np.stack([np.cos(E) * np.sin(A), np.cos(E) * np.cos(A), np.sin(E)], -1)
  uv = np.stack([A / (2 * np.pi), 1.0 - (np.pi / 2 - E) / np.pi], -1)
  idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
  a, b = idx[:-1, :-1], idx[:-1, 1:]
  c, d = idx[1:, :-1], idx[1:, 1:]
  # Winding chosen so the faces point inward (seen from the centre).
  faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                          np.stack([b, c, d], -1).reshape(-1, 3)])
  pos = pos.reshape(-1, 3)
  return shapes.Part(pos.astype(np.float32), (-pos / radius).astype(np.float32),
                     uv.reshape(-1, 2).astype(np.float32), faces.astype(np.int32),
                     sky_img, 1.0, emissive=True)


def irradiance(normals: np.ndarray, lighting: Lighting) -> np.ndarray:
  """Lambertian light arriving at surfaces with these normals [N, 3], as a
  linear-RGB multiplier of the albedo [N, 3]: ambient + a hemispherical sky
  (full on upward faces, half on walls, none on downward ones) + the sun."""
  n = np.asarray(normals, np.float64)
  up = np.clip(0.5 + 0.5 * n[:, 2], 0.0, 1.0)[:, None]
  sun = np.clip(n @ sun_direction(lighting), 0.0, None)[:, None]
  return (np.asarray(lighting.ambient) + up * np.asarray(lighting.sky_fill) +
          sun * lighting.sun_intensity * np.asarray(lighting.sun_color))


def _mesh(part: shapes.Part, lighting: Lighting):
  """pyrender mesh with the lighting baked into vertex colours.

  Every face of a place is planar with one normal, and the lights are
  directional, so per-vertex Lambert equals per-pixel Lambert. Rendered
  with pyrender's FLAT shader (texture x vertex colour, no gamma step) it
  costs ~1/5 of the PBR shader on llvmpipe (56 vs 320 ms at 640x480,
  measured). Textures are sRGB, so the linear multiplier L becomes
  L^(1/2.2) on the stored colours.
  """
  import pyrender  # pylint: disable=g-import-not-at-top
  tex = pyrender.Texture(source=part.texture, source_channels="RGB")
  mat = pyrender.MetallicRoughnessMaterial(
      baseColorTexture=tex, metallicFactor=0.0, roughnessFactor=part.roughness)
  if part.emissive:  # the sky shines by itself
    shade = np.ones((len(part.positions), 3))
  else:
    shade = np.clip(irradiance(part.normals, lighting), 0, 1) ** (1 / 2.2)
  color = np.concatenate([shade, np.ones((len(shade), 1))], -1).astype(np.float32)
  prim = pyrender.Primitive(positions=part.positions, normals=part.normals,
                            texcoord_0=part.uvs, color_0=color,
                            indices=part.faces, material=mat)
  return pyrender.Mesh([prim])


def pyrender_scene(place, lighting: Lighting):
  """The place's meshes lit by `lighting`, and its sky dome; render it with
  flat=True (the lighting is in the vertex colours)."""
  import pyrender  # pylint: disable=g-import-not-at-top
  scene = pyrender.Scene(ambient_light=np.zeros(3), bg_color=[0, 0, 0, 0])
  for part in place.parts:
    scene.add(_mesh(part, lighting))
  sky_img = tx.sky(tx.rng_for(place.seed, place.name, "sky", lighting.name),
                   lighting.sky)
  scene.add(_mesh(dome(sky_img, place.dome_radius), lighting))
  return scene
