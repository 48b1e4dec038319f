"""Every stage's preset table speaks the names posejax.presets defines, and
the sizes that tie stages together (shard side, training crop) agree."""

import pytest

from configs import common
from posejax import configlib
from posejax import prepare
from posejax import presets
from posejax.scene import pipeline
from posejax.synth import dense
from posejax.synth import photos
from posejax.synth import sampler


def test_every_preset_table_uses_the_known_names():
  tables = {"pipeline.SIFT": pipeline.SIFT, "dense.PRESETS": dense.PRESETS,
            "sampler.PRESETS": sampler.PRESETS,
            "photos.SHARD_IMAGES": photos.SHARD_IMAGES,
            "presets.SHARD_SIZE": presets.SHARD_SIZE}
  for name, table in tables.items():
    assert set(table) <= set(presets.NAMES), name
  assert set(pipeline.SIFT) == set(presets.PREPARE)
  with pytest.raises(configlib.ConfigError, match="preset 'huge'"):
    common.base_config("huge", "", "", "googlenet")


def test_the_prepare_command_offers_the_prepare_presets():
  assert prepare.parse_args(["--scene", "stadium", "--out", "x",
                             "--preset", "tiny"]).preset == "tiny"
  with pytest.raises(SystemExit):
    prepare.parse_args(["--scene", "stadium", "--out", "x", "--preset", "gpu"])


@pytest.mark.parametrize("preset", presets.NAMES)
def test_training_crops_fit_the_shards_they_read(preset):
  c = configlib.load(f"configs/googlepose.py:preset={preset}")
  assert c.data.crop == presets.crop(preset)
  assert c.data.crop < presets.SHARD_SIZE[preset]
  # The numbers the docs and configs quote: Caffe's 224 of 256.
  assert presets.crop(preset) == {"tiny": 56, "demo": 112, "gpu": 224,
                                  "paper": 224}[preset]


@pytest.mark.parametrize("preset", presets.NAMES)
@pytest.mark.parametrize("config", ["caffepose", "googlepose", "vggpose",
                                    "posenet"])
def test_every_config_loads_at_every_preset(config, preset):
  c = configlib.load(f"configs/{config}.py:preset={preset}")
  assert c.preset == preset and c.data.crop == presets.crop(preset)


def test_posenet_star_takes_googleposes_schedule_but_not_its_extras():
  """The baseline's demo recipe: GoogLePose's warm-up and cosine, without
  the GroupNorm and CoordConv that measured no better for it."""
  star = configlib.load("configs/posenet.py:preset=demo")
  goog = configlib.load("configs/googlepose.py:preset=demo")
  assert (star.optim.decay, star.optim.warmup_steps, star.total_steps) == (
      goog.optim.decay, goog.optim.warmup_steps, goog.total_steps)
  assert (star.model.norm, star.model.coords) == ("none", False)
  assert (goog.model.norm, goog.model.coords) == ("group", True)
  with pytest.raises(configlib.ConfigError, match="norm 'batch'"):
    configlib.load("configs/posenet.py:preset=demo,norm=batch")
  with pytest.raises(configlib.ConfigError, match="at preset paper"):
    configlib.load("configs/posenet.py:preset=paper,norm=group")
