"""Experiment configs: `path.py[:k=v,...]` specs and `--config.a.b=v` overrides.

A config file defines `get_config(arg)`; `arg` is the text after ':' in the
spec, which the file usually turns into a ConfigDict with `parse_arg`
(big_vision style: `configs/googlepose.py:preset=tiny,scene_dir=data/x`).
The loaded config is locked, so a misspelt field fails at once with the
closest valid names instead of silently creating a new field.

Works with or without absl: `load(spec, overrides)` needs no flags at all,
and `split_argv` pulls the config flags out of an argv list, so a program
run under `absl.app.run` can pass its leftover argv here (see
`absl_flags_parser`).
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import json
import pathlib
import sys
from typing import Any, Sequence

import ml_collections

from posejax import atomic


class ConfigError(ValueError):
  """A config spec, arg or override that cannot be applied."""


def _parse_bool(text: str, where: str) -> bool:
  lowered = text.strip().lower()
  if lowered in ("true", "1", "yes"):
    return True
  if lowered in ("false", "0", "no"):
    return False
  raise ConfigError(f"{where}: {text!r} is not a bool (use true or false)")


def parse_value(text: str, default: Any, where: str) -> Any:
  """Parses `text` to the type of `default`."""
  if isinstance(default, bool):
    return _parse_bool(text, where)
  try:
    if isinstance(default, int):
      return int(text)
    if isinstance(default, float):
      return float(text)
    if isinstance(default, str):
      return text
    if default is None or isinstance(default, (tuple, list, dict)):
      try:
        value = ast.literal_eval(text)
      except (ValueError, SyntaxError):
        if default is None:
          return text  # an unset string field, e.g. init_from=None
        raise
      if isinstance(default, tuple) and isinstance(value, list):
        value = tuple(value)
      return value
  except (ValueError, SyntaxError) as e:
    raise ConfigError(f"{where}: cannot parse {text!r} as "
                      f"{type(default).__name__}: {e}") from None
  raise ConfigError(f"{where}: fields of type {type(default).__name__} "
                    "cannot be set from text")


def _suggest(name: str, valid: Sequence[str]) -> str:
  close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
  hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
  return f"{hint} Valid keys: {', '.join(sorted(valid))}."


def parse_arg(arg: str | None, **defaults) -> ml_collections.ConfigDict:
  """Parses a `k=v,k2=v2` config arg, typing each value like its default.

  A bare `k` sets a bool default to True. Unknown keys are an error.
  """
  out = ml_collections.ConfigDict(defaults)
  if not arg:
    return out
  for item in arg.split(","):
    if not item:
      continue
    key, sep, text = item.partition("=")
    key = key.strip()
    if key not in defaults:
      raise ConfigError(f"config arg {key!r} is not known." +
                        _suggest(key, list(defaults)))
    if not sep:
      if not isinstance(defaults[key], bool):
        raise ConfigError(f"config arg {key!r} needs a value ({key}=...)")
      out[key] = True
    else:
      out[key] = parse_value(text, defaults[key], f"config arg {key}")
  return out


def _import_file(path: pathlib.Path):
  if not path.is_file():
    raise ConfigError(f"config file {path} does not exist")
  spec = importlib.util.spec_from_file_location(f"_posejax_config_{path.stem}",
                                                path)
  module = importlib.util.module_from_spec(spec)
  # A config imports its shared fields as `from configs import common`: the
  # folder above the config's own is put first on the path while it loads,
  # so that resolves to the config's own configs/ from any working folder.
  root = str(path.resolve().parent.parent)
  sys.path.insert(0, root)
  try:
    spec.loader.exec_module(module)
  finally:
    sys.path.remove(root)
  if not hasattr(module, "get_config"):
    raise ConfigError(f"config file {path} defines no get_config(arg)")
  return module


def override(config: ml_collections.ConfigDict, dotted: str,
             text: str) -> None:
  """Sets `config.<dotted>` from text, typed like the current value."""
  node = config
  parts = dotted.split(".")
  for depth, part in enumerate(parts):
    keys = list(node.keys())
    if part not in keys:
      prefix = ".".join(parts[:depth])
      where = f"config.{prefix}" if prefix else "config"
      raise ConfigError(f"--config.{dotted}: {where} has no field {part!r}." +
                        _suggest(part, keys))
    if depth < len(parts) - 1:
      node = node[part]
      if not isinstance(node, ml_collections.ConfigDict):
        raise ConfigError(f"--config.{dotted}: {'.'.join(parts[:depth + 1])} "
                          "is not a group of fields")
  current = node[parts[-1]]
  if isinstance(current, ml_collections.ConfigDict):
    raise ConfigError(f"--config.{dotted} is a group; set one of its fields: "
                      f"{', '.join(sorted(current.keys()))}")
  with node.unlocked():
    node[parts[-1]] = parse_value(text, current, f"--config.{dotted}")


def load(spec: str, overrides: Sequence[tuple[str, str]] = ()
         ) -> ml_collections.ConfigDict:
  """Loads `path.py[:arg]`, applies (dotted, text) overrides, locks it."""
  path, _, arg = spec.partition(":")
  module = _import_file(pathlib.Path(path))
  config = module.get_config(arg or None)
  if not isinstance(config, ml_collections.ConfigDict):
    raise ConfigError(f"{path}: get_config must return a ConfigDict")
  config.lock()
  for dotted, text in overrides:
    override(config, dotted, text)
  return config


def split_argv(argv: Sequence[str]) -> tuple[str | None, list[tuple[str, str]],
                                              list[str]]:
  """Pulls `--config SPEC` and `--config.a.b=v` out of argv.

  Returns (spec, overrides, rest): the rest goes to the program's own
  argument parser.
  """
  spec, overrides, rest = None, [], []
  args = list(argv)
  i = 0
  while i < len(args):
    a = args[i]
    if a == "--config" or a.startswith("--config="):
      if a == "--config":
        if i + 1 >= len(args):
          raise ConfigError("--config needs a value: path.py[:k=v,...]")
        spec, i = args[i + 1], i + 1
      else:
        spec = a.split("=", 1)[1]
    elif a.startswith("--config."):
      body = a[len("--config."):]
      if "=" in body:
        dotted, text = body.split("=", 1)
      else:
        if i + 1 >= len(args):
          raise ConfigError(f"{a} needs a value")
        dotted, text, i = body, args[i + 1], i + 1
      overrides.append((dotted, text))
    else:
      rest.append(a)
    i += 1
  return spec, overrides, rest


def absl_flags_parser(argv: Sequence[str]) -> list[str]:
  """A `flags_parser` for absl.app.run that leaves config flags to us.

  `app.run(main, flags_parser=configlib.absl_flags_parser)` lets absl parse
  its own flags while `--config...` stays in the argv handed to main.
  """
  from absl import flags  # pylint: disable=g-import-not-at-top
  spec, overrides, rest = split_argv(argv)
  rest = flags.FLAGS(rest, known_only=True)
  config_args = ([f"--config={spec}"] if spec else []) + [
      f"--config.{k}={v}" for k, v in overrides]
  return list(rest[:1]) + config_args + list(rest[1:])


def to_json(config: ml_collections.ConfigDict) -> str:
  """The resolved config as JSON (what a workdir's config.json holds)."""
  return json.dumps(config.to_dict(), indent=2, sort_keys=True, default=str)


def from_json_file(path: str | pathlib.Path) -> ml_collections.ConfigDict:
  """Reads a workdir's config.json back, locked (its checksum checked:
  posejax.train writes it with one)."""
  path = pathlib.Path(path)
  try:
    return from_json_text(path.read_text(), path)
  except (OSError, ValueError) as e:
    raise ConfigError(f"cannot read config {path}: {e}") from None


def from_json_text(text: str, source="config") -> ml_collections.ConfigDict:
  """to_json's text back as a locked config."""
  data = atomic.checked(json.loads(text), source)
  if not isinstance(data, dict):
    raise ValueError("a config is a JSON object")
  config = ml_collections.ConfigDict(data)
  config.lock()
  return config
