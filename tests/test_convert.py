"""A torchvision-keyed torch model, converted, computes the same in JAX."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from benchmarks import torch_models  # pylint: disable=wrong-import-position
from posejax.models import convert_torch  # pylint: disable=wrong-import-position
from posejax.models import xla_cpu  # pylint: disable=wrong-import-position
from posejax.models import get_model_cls  # pylint: disable=wrong-import-position


def _randomized(name: str, seed: int = 0):
  """A torch model with O(1) activations and non-trivial BN statistics.

  torchvision's own init (N(0, 0.01) linears) makes the features so small
  that any converter would pass a 1e-4 test; He init keeps them O(1).
  """
  torch.manual_seed(seed)
  model = torch_models.MODELS[name]()
  for m in model.modules():
    if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear)):
      torch.nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
      if m.bias is not None:
        torch.nn.init.uniform_(m.bias, -0.1, 0.1)
    elif isinstance(m, torch.nn.BatchNorm2d):
      with torch.no_grad():
        m.running_mean.uniform_(-0.5, 0.5)
        m.running_var.uniform_(0.5, 2.0)
        m.weight.uniform_(0.5, 1.5)
        m.bias.uniform_(-0.2, 0.2)
  return model.eval()


def _check(name: str, size: int):
  model = _randomized(name)
  x = np.random.default_rng(0).normal(size=(2, 3, size, size)).astype(np.float32)
  with torch.no_grad():
    ref = model.pre_logits(torch.from_numpy(x)).numpy()
  sd = {k: v.numpy() for k, v in model.state_dict().items()}
  arrays = convert_torch.convert(name, sd)
  jax_model = get_model_cls(convert_torch.MODELS[name])(variant="torchvision",
                                                        dropout=False)
  variables = xla_cpu.init_variables(jax_model, (1, size, size, 3), 0)
  import tempfile, pathlib  # pylint: disable=g-import-not-at-top,multiple-imports
  with tempfile.TemporaryDirectory() as d:
    path = pathlib.Path(d) / "w.npz"
    convert_torch.save_npz(arrays, path)
    variables, loaded, fresh = convert_torch.load_into(variables, path)
  assert len(loaded) == len(arrays)
  # Only the paper's new layers start fresh (and VGG's aux head, which
  # torchvision does not have).
  new = ("fc_new", "fc_out") + (("aux1/",) if name == "vgg16" else ())
  assert fresh and all(any(n in f for n in new) for f in fresh), fresh
  _, extras = jax_model.apply(variables, x.transpose(0, 2, 3, 1))
  out = np.asarray(extras["pre_logits"])
  assert out.shape == ref.shape
  assert np.abs(ref).max() > 0.5, "features too small for the test to mean much"
  diff = np.abs(out - ref).max()
  assert diff <= 1e-4 * max(1.0, np.abs(ref).max() / 10), (
      f"{name}: max abs diff {diff} (features up to {np.abs(ref).max()})")
  return diff


def test_alexnet_matches_torch():
  _check("alexnet", 96)  # 2x2 conv5 map: exercises the adaptive pool


@pytest.mark.slow
def test_vgg16_matches_torch():
  _check("vgg16", 64)


@pytest.mark.slow
def test_googlenet_matches_torch():
  _check("googlenet", 96)


def test_converter_refuses_pickled_code(tmp_path):
  import pickle  # pylint: disable=g-import-not-at-top

  class Evil:
    def __reduce__(self):
      return (print, ("this must never run",))

  path = tmp_path / "evil.pth"
  path.write_bytes(pickle.dumps({"w": Evil()}))
  with pytest.raises(convert_torch.ConvertError, match="weights-only"):
    convert_torch.load_state_dict(path)


def test_shape_mismatch_names_the_array(tmp_path):
  arrays = {"params/conv1/kernel": np.zeros((3, 3, 3, 3), np.float32)}
  convert_torch.save_npz(arrays, tmp_path / "w.npz")
  model = get_model_cls("caffenet")(variant="torchvision", width=0.125)
  variables = xla_cpu.init_variables(model, (1, 64, 64, 3), 0)
  with pytest.raises(ValueError, match="params/conv1/kernel"):
    convert_torch.load_into(variables, tmp_path / "w.npz")
