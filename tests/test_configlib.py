"""Config specs and overrides: typed, strict, and helpful when misspelt."""

import subprocess
import sys
import textwrap

import pytest

from posejax import configlib

CONFIG = textwrap.dedent('''
    import ml_collections
    from posejax import configlib

    def get_config(arg=None):
      arg = configlib.parse_arg(arg, preset="demo", scene_dir="", flip=False,
                                steps=10)
      config = ml_collections.ConfigDict()
      config.preset = arg.preset
      config.scene_dir = arg.scene_dir
      config.flip = arg.flip
      config.total_steps = arg.steps
      config.optim = dict(lr=1e-3, momentum=0.9, nesterov=False)
      config.init_from = None
      config.crop = (112, 112)
      return config
''')


@pytest.fixture
def config_file(tmp_path):
  path = tmp_path / "exp.py"
  path.write_text(CONFIG)
  return path


def test_arg_string_is_typed_from_defaults(config_file):
  config = configlib.load(f"{config_file}:preset=tiny,steps=3,flip")
  assert config.preset == "tiny" and config.total_steps == 3
  assert config.flip is True


def test_overrides_are_typed_and_strict_about_bools(config_file):
  config = configlib.load(str(config_file), [
      ("optim.lr", "0.5"), ("optim.nesterov", "true"), ("crop", "(96, 96)"),
      ("init_from", "weights.npz")])
  assert config.optim.lr == 0.5 and config.optim.nesterov is True
  assert config.crop == (96, 96) and config.init_from == "weights.npz"
  with pytest.raises(configlib.ConfigError, match="not a bool"):
    configlib.load(str(config_file), [("optim.nesterov", "maybe")])
  with pytest.raises(configlib.ConfigError, match="cannot parse"):
    configlib.load(str(config_file), [("optim.lr", "fast")])


def test_misspelt_override_suggests_the_field(config_file):
  with pytest.raises(configlib.ConfigError, match="Did you mean 'lr'"):
    configlib.load(str(config_file), [("optim.lrr", "1")])
  with pytest.raises(configlib.ConfigError, match="Did you mean 'steps'"):
    configlib.load(f"{config_file}:stepz=3")


def test_loaded_config_is_locked(config_file):
  config = configlib.load(str(config_file))
  with pytest.raises(AttributeError):
    config.optim.lrr = 1.0


def test_split_argv_takes_config_flags_in_both_spellings():
  spec, overrides, rest = configlib.split_argv(
      ["--config", "c.py:preset=tiny", "--workdir", "w", "--config.optim.lr=2",
       "--config.flip", "false"])
  assert spec == "c.py:preset=tiny"
  assert overrides == [("optim.lr", "2"), ("flip", "false")]
  assert rest == ["--workdir", "w"]


def test_works_under_absl_app_run(config_file, tmp_path):
  script = tmp_path / "main.py"
  script.write_text(textwrap.dedent('''
      import sys
      from absl import app
      from posejax import configlib

      def main(argv):
        spec, overrides, _ = configlib.split_argv(argv[1:])
        config = configlib.load(spec, overrides)
        print("lr", config.optim.lr, config.preset)

      app.run(main, flags_parser=configlib.absl_flags_parser)
  '''))
  out = subprocess.run(
      [sys.executable, str(script), f"--config={config_file}:preset=tiny",
       "--config.optim.lr=0.25"], capture_output=True, text=True, check=True)
  assert "lr 0.25 tiny" in out.stdout


def test_json_round_trip(config_file, tmp_path):
  config = configlib.load(str(config_file))
  (tmp_path / "config.json").write_text(configlib.to_json(config))
  back = configlib.from_json_file(tmp_path / "config.json")
  assert back.optim.lr == config.optim.lr and back.preset == "demo"
