"""The dense model's parameters and the error every step of its build raises.

One frozen DenseConfig runs through stereo (posejax.synth.stereo), fusion,
texturing and meshing; the named presets are posejax.synth.dense.PRESETS.
Its own module, so each of those steps reads it without importing another.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class DenseConfig:
  """Parameters of the dense model (stereo depths, fusion, mesh); the
  presets are in posejax.synth.dense.PRESETS."""
  long_side: int = 160        # depth-map resolution (long side, pixels)
  num_depths: int = 64        # fronto-parallel planes (inverse depth)
  ground_planes: int = 32     # ground-parallel planes (inverse height)
  num_sources: int = 4        # neighbours per reference frame
  window: int = 5             # NCC window (pixels, odd)
  min_ncc: float = 0.5        # best-half mean NCC a depth must reach
  min_std: float = 0.01       # ref-window std (0..1 grey): textureless below
  check_views: int = 6        # neighbours used for the consistency check
  min_consistent: int = 1     # of which this many must agree
  reproj_px: float = 2.0      # consistency: reprojection error (pixels)
  rel_depth: float = 0.02     # consistency: relative depth difference
  jump_base: float = 0.1      # mesh: relative depth jump allowed, plus
  jump_per_stride: float = 0.05  # this much per grid stride
  fill_px: int = 4            # fill holes up to this radius before meshing
  plane_fill_tol: float = 0.03  # fill enclosed holes whose rim fits a plane
                                # to this relative inverse depth (0: off)
  plane_fill_max: float = 0.3   # ... up to this fraction of the depth map
  dedupe_drawn: bool = False  # dedupe against what meshes draw at the stride
  max_faces: int = 120_000    # mesh budget (the stride grows to fit)
  texture_short: int = 512    # texture short side (pixels)
  # The surface: "fused" fuses every depth map into one TSDF surface
  # textured by the frame that sees each triangle best (posejax.synth.fusion);
  # "views" meshes each frame's own depth grid, which on real captures
  # overlap in fins (fox testA: 15.0 against 20.3 dB, gradient NCC 0.25
  # against 0.71; docs/synthesis.md, "A fused surface").
  surface: str = "fused"
  max_voxels: int = 16_000_000  # fused: TSDF grid budget
  tsdf_band: float = 0.03     # fused: truncation band, relative to depth
  tsdf_min_weight: float = 2.0  # fused: views a sample needs to be surface
  texture_min_cos: float = 0.05  # fused: a texturing view faces the triangle
                                 # (0.2 left the stadium's far ground bare)
  occlusion_tol: float = 0.03   # fused: relative depth slack of visibility
  max_points: int = 400_000   # fused cloud cap


class DenseError(ValueError):
  """A scene directory the dense model cannot be built from or read."""
