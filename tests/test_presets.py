"""Every stage's preset table speaks the names posejax.presets defines, and
the sizes that tie stages together (shard side, training crop) agree."""

import pytest

from configs import common
from posejax import configlib
from posejax import prepare
from posejax import presets
from posejax import synthesize
from posejax.synth import dense
from posejax.synth import sampler


def test_every_preset_table_uses_the_known_names():
  tables = {"prepare.SIFT": prepare.SIFT, "dense.PRESETS": dense.PRESETS,
            "sampler.PRESETS": sampler.PRESETS,
            "synthesize.SHARD_IMAGES": synthesize.SHARD_IMAGES,
            "presets.SHARD_SIZE": presets.SHARD_SIZE}
  for name, table in tables.items():
    assert set(table) <= set(presets.NAMES), name
  assert set(prepare.SIFT) == set(presets.PREPARE)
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
