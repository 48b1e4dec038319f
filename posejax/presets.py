"""The presets: one size of the whole pipeline, chosen by name.

Every command takes the same names (`prepare --preset`, `synthesize
--preset`, `configs/*.py:preset=`). Each stage keeps the table of its own
knobs beside the code that reads them:

| stage | where its preset table is | what it sets |
|---|---|---|
| procedural capture | scene.procedural.capture.PRESETS, and the walks in stadium.py / courtyard.py | frames, resolution, path |
| prepare | scene.pipeline.SIFT | SIFT image size and feature budget |
| dense model | synth.dense.PRESETS | depth maps, mesh size |
| sampler | synth.sampler.PRESETS | photo count, grid, yaw window, coverage |
| synthesize | synth.photos.SHARD_IMAGES | photos per shard |
| training | configs/common.py:base_config | width, batch, steps, schedule, logging |

The sizes that tie stages together are said once, here: the side of the
square shards a scene is prepared with, and the centre crop training takes
from them. tests/test_presets.py checks that every table above uses these
names and nothing else.
"""

NAMES = ("tiny", "demo", "gpu", "paper")

# The side of the square real-frame and synthesized shards. gpu trains on a
# demo capture prepared at 256 px (prepare --shard_size 256,
# docs/accelerator.md), so only tiny, demo and paper are prepare presets.
SHARD_SIZE = {"tiny": 64, "demo": 128, "gpu": 256, "paper": 256}
PREPARE = ("tiny", "demo", "paper")


def crop(preset: str) -> int:
  """The training crop: the centre 7/8 of the shard side (Caffe's 224 of
  256), so a shifted or turned crop keeps a margin of real pixels."""
  return SHARD_SIZE[preset] * 7 // 8
