"""The four models: their shapes, Caffe's layers, and that each can fit
32 training images to the precision the paper's method needs."""

from __future__ import annotations

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from posejax import configlib, geometry
from posejax.models import backends, get_model_cls, layers, xla_cpu
from posejax.training import inference, losses, preprocessing

torch = pytest.importorskip("torch")


@pytest.mark.parametrize("name,extras", [
    ("caffenet", set()), ("googlenet", {"aux1", "aux2"}),
    ("vgg16", {"aux1"}), ("posenet", {"aux1", "aux2"})])
def test_models_return_pose_and_named_aux_heads(name, extras):
  model = get_model_cls(name)(width=0.125)
  variables = xla_cpu.init_variables(model, (1, 56, 56, 3), 0)
  pose, out = model.apply(variables, jnp.ones((2, 56, 56, 3)))
  assert pose.shape == (2, 7 if name == "posenet" else 6)
  assert set(out) == extras | {"pre_logits"}
  for k in extras:
    assert out[k].shape == pose.shape


def test_spatial_pool_head_sees_where_things_are():
  """model.pool=2: the head reads the last map as a 2 x 2 grid of means
  (where things are), whose average is the paper's global mean (pool=1)."""
  import ml_collections  # pylint: disable=g-import-not-at-top
  from posejax import models  # pylint: disable=g-import-not-at-top
  config = ml_collections.ConfigDict(dict(
      name="googlenet", width=0.125, head_dim=64, dropout=False,
      variant="caffe", norm="group", pool=2))
  model = models.build(config, "pose6")
  variables = xla_cpu.init_variables(model, (1, 64, 64, 3), 0)
  image = jax.random.normal(jax.random.key(0), (1, 64, 64, 3))
  _, out = model.apply(variables, image)
  # The same weights with the head cut to the global mean's width.
  flat_variables = jax.tree_util.tree_map(lambda v: v, variables)
  fc_new = flat_variables["params"]["head"]["fc_new"]
  fc_new["kernel"] = fc_new["kernel"][:out["pre_logits"].shape[1] // 4]
  _, flat_out = model.clone(pool=1).apply(flat_variables, image)
  assert out["pre_logits"].shape[1] == 4 * flat_out["pre_logits"].shape[1]
  # Each of the four bins is a mean over its quarter; their mean is the
  # global mean the paper's head reads (the 64 px map is 2 x 2).
  bins = out["pre_logits"].reshape(1, -1, 4)
  np.testing.assert_allclose(bins.mean(-1), flat_out["pre_logits"],
                             rtol=1e-5, atol=1e-6)
  config.name = "caffenet"
  with pytest.raises(ValueError, match="model.pool=2 applies to googlenet"):
    models.build(config, "pose6")


def test_coords_channels_say_where_each_pixel_is():
  """model.coords: conv1 reads the image plus column and row in [-1, 1], and
  only those two channels' weights separate coords from plain."""
  import ml_collections  # pylint: disable=g-import-not-at-top
  from posejax import models  # pylint: disable=g-import-not-at-top
  x = jnp.zeros((2, 5, 7, 3))
  grid = layers.add_coords(x)
  assert grid.shape == (2, 5, 7, 5)
  np.testing.assert_allclose(grid[0, 0, :, 3], np.linspace(-1, 1, 7), atol=1e-6)
  np.testing.assert_allclose(grid[1, :, 6, 4], np.linspace(-1, 1, 5), atol=1e-6)
  config = ml_collections.ConfigDict(dict(
      name="googlenet", width=0.125, head_dim=64, dropout=False,
      variant="caffe", norm="group", coords=True))
  model = models.build(config, "pose6")
  variables = xla_cpu.init_variables(model, (1, 64, 64, 3), 0)
  kernel = variables["params"]["conv1"]["conv"]["kernel"]
  assert kernel.shape[2] == 5
  image = jax.random.normal(jax.random.key(0), (1, 64, 64, 3))
  pose, _ = model.apply(variables, image)
  plain = jax.tree_util.tree_map(lambda v: v, variables)
  plain["params"]["conv1"]["conv"]["kernel"] = kernel[:, :, :3]
  plain_pose, _ = model.clone(coords=False).apply(plain, image)
  # The coords are read; float32 sums over 5 or 3 input channels differ in
  # the last digits, amplified by GroupNorm, hence the tolerance below.
  assert np.abs(pose - plain_pose).max() > 1e-3
  zeroed = jax.tree_util.tree_map(lambda v: v, variables)
  zeroed["params"]["conv1"]["conv"]["kernel"] = kernel.at[:, :, 3:].set(0)
  np.testing.assert_allclose(model.apply(zeroed, image)[0], plain_pose,
                             atol=1e-4)
  config.name = "caffenet"
  with pytest.raises(ValueError, match="model.coords applies to googlenet"):
    models.build(config, "pose6")


@pytest.mark.parametrize("name", ["caffenet", "googlenet", "vgg16"])
def test_group_norm_variant_normalizes_every_conv(name):
  """norm="group": a GroupNorm after every conv (no conv bias, no LRN), so
  a batch of wildly scaled inputs still gives O(1) features."""
  model = get_model_cls(name)(width=0.125, norm="group")
  variables = xla_cpu.init_variables(model, (1, 64, 64, 3), 0)
  flat = {"/".join(str(getattr(k, "key", k)) for k in path): v
          for path, v in jax.tree_util.tree_leaves_with_path(
              variables["params"])}
  convs = [k for k in flat if k.endswith("kernel") and "conv" in k]
  norms = [k for k in flat if k.endswith("scale")]
  assert len(convs) == len(norms) > 4
  assert not any(k.endswith("bias") and "conv" in k.split("/")[-2]
                 for k in flat)
  x = jax.random.normal(jax.random.key(0), (2, 64, 64, 3)) * 1e3
  _, out = model.apply(variables, x)
  assert float(jnp.abs(out["pre_logits"]).max()) < 100.0
  with pytest.raises(ValueError, match="norm"):
    get_model_cls(name)(width=0.125, norm="batch").apply(variables, x)


def test_caffenet_has_caffes_layers():
  """Grouped conv2/4/5 and 227 -> 6x6 conv5 maps, as BVLC's deploy.prototxt."""
  model = get_model_cls("caffenet")()
  shapes = jax.eval_shape(lambda: model.init(jax.random.key(0),
                                             jnp.zeros((1, 227, 227, 3))))
  p = shapes["params"]
  assert p["conv1"]["kernel"].shape == (11, 11, 3, 96)
  assert p["conv2"]["kernel"].shape == (5, 5, 48, 256)  # 2 groups
  assert p["conv4"]["kernel"].shape == (3, 3, 192, 384)
  assert p["fc6"]["kernel"].shape == (6 * 6 * 256, 4096)
  n = sum(np.prod(x.shape) for x in jax.tree.leaves(p))
  # CaffeNet's 60,965,224 minus fc8 (4,097,000) plus fc_new (4096*2048 +
  # 2048) and fc_out (2048*6 + 6).
  assert n == 60_965_224 - 4_097_000 + 4096 * 2048 + 2048 + 2048 * 6 + 6


def test_lrn_matches_torch():
  x = np.random.default_rng(0).normal(0, 30, (2, 7, 7, 16)).astype(np.float32)
  ref = torch.nn.LocalResponseNorm(5, alpha=1e-4, beta=0.75, k=1.0)(
      torch.from_numpy(x.transpose(0, 3, 1, 2))).numpy().transpose(0, 2, 3, 1)
  np.testing.assert_allclose(np.asarray(layers.lrn(jnp.asarray(x))), ref,
                             rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("size,window,stride,pad", [
    (54, 3, 2, 0), (13, 3, 2, 0), (14, 3, 2, 0), (7, 2, 2, 0), (9, 3, 1, 1)])
def test_ceil_mode_pool_matches_torch(size, window, stride, pad):
  x = np.random.default_rng(1).normal(size=(1, size, size, 4)).astype(np.float32)
  ref = torch.nn.MaxPool2d(window, stride, pad, ceil_mode=True)(
      torch.from_numpy(x.transpose(0, 3, 1, 2))).numpy().transpose(0, 2, 3, 1)
  for pool in (layers.max_pool, xla_cpu.max_pool):
    out = np.asarray(pool(jnp.asarray(x), window, stride, pad))
    assert out.shape == ref.shape
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("size,window,stride,ceil,pad", [
    (16, 2, 2, False, 0), (15, 2, 2, False, 0), (15, 3, 2, True, 0),
    (13, 3, 2, False, 0), (9, 3, 1, True, 1), (14, 3, 2, True, 0),
    (7, 2, 2, True, 0)])
def test_pool_gradient_matches_reduce_window(size, window, stride, ceil, pad):
  """xla_cpu.max_pool (strided slices, custom gradient) gives reduce_window's
  forward and gradient, ties included: the ReLU before every pool in the
  models makes zeros tie, and select_and_scatter gives a tie's gradient to
  the window's first maximum, as xla_cpu.max_pool does."""
  import flax.linen as nn  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(2)
  x = jnp.asarray(rng.normal(size=(2, size, size, 3)), jnp.float32)
  kernel = jnp.asarray(rng.normal(size=(3, 3, 3, 8)), jnp.float32)
  ceil_pads = layers._ceil_pads(size, window, stride, pad)  # pylint: disable=protected-access
  pads = (ceil_pads,) * 2 if ceil else ((pad, pad), (pad, pad))

  def loss(kernel, pool):
    y = jax.nn.relu(jax.lax.conv_general_dilated(
        x, kernel, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")))
    y = pool(y)
    return jnp.sum(y * jnp.cos(jnp.arange(y.size).reshape(y.shape))), y

  fast = lambda y: xla_cpu.max_pool(y, window, stride, pad, ceil=ceil)
  ref = lambda y: nn.max_pool(y, (window, window), (stride, stride), pads)
  (_, y_fast), g_fast = jax.value_and_grad(loss, has_aux=True)(kernel, fast)
  (_, y_ref), g_ref = jax.value_and_grad(loss, has_aux=True)(kernel, ref)
  np.testing.assert_array_equal(np.asarray(y_fast), np.asarray(y_ref))
  np.testing.assert_allclose(np.asarray(g_fast), np.asarray(g_ref),
                             rtol=1e-5, atol=1e-5)
  # The input's own gradient, ties and all, against select_and_scatter's.
  dx = lambda pool: jax.grad(lambda v: jnp.sum(
      pool(jax.nn.relu(v)) * jnp.sin(jnp.arange(pool(v).size).reshape(
          pool(v).shape))))(x)
  np.testing.assert_allclose(np.asarray(dx(fast)), np.asarray(dx(ref)),
                             rtol=1e-6, atol=1e-6)
  torch_out = torch.nn.MaxPool2d(window, stride, pad, ceil_mode=ceil)(
      torch.from_numpy(np.array(x).transpose(0, 3, 1, 2))).numpy()
  np.testing.assert_array_equal(
      np.asarray(fast(x)), torch_out.transpose(0, 2, 3, 1))


def test_stored_relu_is_relu_behind_a_conditional():
  """xla_cpu.relu gives ReLU's values and gradients, NaN included; under
  differentiation its output and gradient come out of conditionals
  (what keeps XLA from recomputing them in every consumer; jax would inline
  a cond whose branches were the same), and inference has none."""
  rng = np.random.default_rng(3)
  x = rng.normal(size=(2, 5, 5, 4)).astype(np.float32)
  x[0, 0, 0, 0] = np.nan  # the predicate's element: the other branch
  x[1, 2, 2, 1] = np.nan
  for v in (jnp.asarray(x), jnp.asarray(np.nan_to_num(x))):
    weights = jnp.cos(jnp.arange(v.size, dtype=jnp.float32)).reshape(v.shape)
    f = lambda relu: jax.value_and_grad(lambda u: jnp.sum(relu(u) * weights))
    ref_out, ref_grad = f(jax.nn.relu)(v)
    out, grad = f(xla_cpu.relu)(v)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(ref_out))
    np.testing.assert_array_equal(np.asarray(grad), np.asarray(ref_grad))
    np.testing.assert_array_equal(np.asarray(xla_cpu.relu(v)),
                                  np.asarray(jax.nn.relu(v)))
  conds = lambda f: (lambda t: t.count("stablehlo.case") + t.count(
      "stablehlo.if"))(jax.jit(f).lower(jnp.asarray(x)).as_text())
  assert conds(jax.grad(lambda u: jnp.sum(xla_cpu.relu(u)))) == 2
  assert conds(xla_cpu.relu) == 0  # inference: plain ReLU


def test_after_is_x_behind_a_conditional_on_the_tree():
  """xla_cpu.after returns x exactly (also when the tree holds a NaN, the
  predicate's other branch), through one conditional whose predicate reads
  every leaf of the tree: the dependency that orders micro-batches."""
  x = jnp.asarray(np.random.default_rng(5).normal(size=(3, 4)), jnp.float32)
  for fill in (1.0, np.nan):
    tree = {"a": jnp.full((2, 3), fill, jnp.float32),
            "b": [jnp.zeros((5,), jnp.float32), jnp.ones((), jnp.float32)]}
    np.testing.assert_array_equal(np.asarray(jax.jit(xla_cpu.after)(x, tree)),
                                  np.asarray(x))
  jaxpr = jax.make_jaxpr(xla_cpu.after)(x, tree).jaxpr
  assert [e.primitive.name for e in jaxpr.eqns].count("cond") == 1
  read = {v for e in jaxpr.eqns for v in e.invars
          if type(v).__name__ != "Literal"}
  assert set(jaxpr.invars) <= read, "a leaf (or x) does not reach the cond"
  text = jax.jit(xla_cpu.after).lower(x, tree).as_text()
  assert text.count("stablehlo.case") + text.count("stablehlo.if") == 1


# ------------------------------------------------------------------ fitting


def _fit(config_name: str, steps: int, n: int = 32, size: int = 32,
         lr: float = 3e-4):
  """Trains on n images (full batch) and returns their errors in eval mode."""
  import sys, pathlib  # pylint: disable=g-import-not-at-top,multiple-imports
  sys.path.insert(0, str(pathlib.Path(__file__).parent))
  import test_train as tt  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(5)
  rows = tt.random_rows(n, rng)
  images = tt.pose_images(rows, size, rng)
  config = configlib.load(
      f"configs/{config_name}.py:preset=tiny",
      [("batch_size", str(n)), ("data.crop", str(size)),
       ("optim.base_lr", str(lr)), ("optim.decay_epochs", str(steps * 0.6)),
       ("optim.decay_factor", "0.1"),
       # The recipe these thresholds were measured with (docs/training.md):
       # the layouts as published, raw units, step decay.
       ("model.norm", "none"), ("model.anchors", "0"),
       ("model.rotation_anchors", "0"), ("loss.units", "raw"),
       ("loss.rotation", "euler"), ("optim.decay", "step"),
       ("optim.warmup_steps", "0")] + (
           # Metres and degrees share one loss; w (the paper's per-dimension
           # weight) asks for 0.05 m as firmly as for 0.5 deg.
           [("loss.w", "(10.0, 10.0, 10.0, 1.0, 1.0, 1.0)")]
           if config_name != "posenet" else
           # beta = 500 prices 0.5 deg like 2 m; 10 makes it ~0.05 m.
           [("loss.beta", "10.0")]))
  mean = images.reshape(-1, 3).mean(0)
  t = losses.targets(rows, losses.target_kind(config.loss))
  stats = {"mean": mean.tolist(), "target_mean": t.mean(0).tolist(),
           "target_std": np.maximum(t.std(0), 1e-2).tolist()}
  state, step, data = tt._state_and_step(config, jax.devices()[:1], stats)
  batch = {"image": preprocessing.normalize(images, mean, config.data.std),
           "pose": rows.astype(np.float32)}
  batch = {k: jax.device_put(v, data) for k, v in batch.items()}
  key = jax.random.key_data(jax.random.key(0))
  for i in range(steps):
    state, metrics = step(state, batch, key)
    if i % 100 == 0 or i == steps - 1:  # shown by pytest on failure
      print(i, {k: float(v) for k, v in metrics.items()
                if "median" in k or k == "train/loss"})
  variables = state.variables
  predicted = inference.Predictor(config, jax.device_get(variables), stats)(images)
  r_p, p_p = geometry.pose_from_label(predicted)
  r_t, p_t = geometry.pose_from_label(rows)
  return (geometry.position_error_m(p_p, p_t),
          geometry.rotation_error_deg(r_p, r_t))


@pytest.mark.slow
@pytest.mark.parametrize("config_name", ["caffepose", "googlepose", "vggpose",
                                         "posenet"])
def test_each_model_fits_32_images(config_name):
  # CaffeNet's stride-4 conv1 and three 3/2 pools need >= 64 pixels.
  # Adam rates that converged here (CaffeNet diverged at 2e-3).
  lr = 3e-4 if config_name == "caffepose" else 1e-3
  # GoogLeNet's loss spikes once at 1e-3 in raw units (step 300 on a 2-core
  # AMD EPYC: 24 -> 390), and 500 steps then left 0.078 m, where earlier
  # CI machines had passed; with 800 (decay at 480) it ends at 0.002 m.
  steps = 800 if config_name == "googlepose" else 500
  pos, rot = _fit(config_name, steps=steps,
                  size=64 if config_name == "caffepose" else 32, lr=lr)
  # Median training error, the statistic the paper reports (the worst of
  # the 32 images lags: caffepose reached 0.056 m / 1.8 deg max in 500 steps).
  assert np.median(pos) < 0.05, f"median position error {np.median(pos):.3f} m"
  assert np.median(rot) < 0.5, f"median rotation error {np.median(rot):.3f} deg"


@pytest.mark.parametrize("shape", [(2, 7, 9, 5), (3, 32, 32, 4), (1, 1, 1, 3)])
def test_conv_bias_gradient_is_the_sum_over_rows(shape):
  """xla_cpu.Conv's bias gradient (sum_rows, padded folds of 32) equals a
  float64 sum of the incoming gradient, for row counts that are and are not
  multiples of 32."""
  rng = np.random.default_rng(3)
  g = rng.normal(size=shape).astype(np.float32)
  np.testing.assert_allclose(np.asarray(xla_cpu.sum_rows(jnp.asarray(g))),
                             g.astype(np.float64).sum((0, 1, 2)),
                             rtol=1e-5, atol=1e-5)
  y = jnp.zeros(shape, jnp.float32)
  _, vjp = jax.vjp(xla_cpu.add_bias, y, jnp.zeros(shape[-1], jnp.float32))
  dy, db = vjp(jnp.asarray(g))
  np.testing.assert_array_equal(np.asarray(dy), g)
  np.testing.assert_allclose(np.asarray(db),
                             g.astype(np.float64).sum((0, 1, 2)),
                             rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("features,groups", [(4, 2), (6, 6)])
def test_conv_modules_match_flax_conv(features, groups):
  """Both forms of Conv (plain, and XLA:CPU's, whose depthwise conv is
  strided slices) have nn.Conv's parameter tree and forward: grouped or
  depthwise, strided, padded."""
  import flax.linen as nn  # pylint: disable=g-import-not-at-top
  x = jnp.asarray(np.random.default_rng(4).normal(size=(2, 11, 11, 6)),
                  jnp.float32)
  kw = dict(features=features, kernel_size=(3, 3), strides=(2, 2),
            padding=((1, 1), (1, 1)), feature_group_count=groups)
  ref = nn.Conv(**kw)
  params = ref.init(jax.random.key(0), x)
  params = jax.tree.map(lambda p: p + 0.1, params)  # a non-zero bias
  for ours in (layers.Conv(**kw), xla_cpu.Conv(**kw)):
    assert (jax.tree.map(jnp.shape, ours.init(jax.random.key(0), x)) ==
            jax.tree.map(jnp.shape, params))
    np.testing.assert_allclose(np.asarray(ours.apply(params, x)),
                               np.asarray(ref.apply(params, x)),
                               rtol=1e-5, atol=1e-5)


def test_folded_frozen_batchnorm_matches_flax_batchnorm():
  """Conv(out_affine=FrozenBatchNorm) = nn.Conv then nn.BatchNorm at its
  running statistics: same variables, same output, same gradients for the
  kernel, BN scale and BN bias (the fold moves the affine into the kernel)."""
  import flax.linen as nn  # pylint: disable=g-import-not-at-top

  class Folded(nn.Module):
    @nn.compact
    def __call__(self, x):
      affine = layers.FrozenBatchNorm(epsilon=1e-3, name="bn")(5)
      return layers.Conv(5, (3, 3), padding=((1, 1), (1, 1)), use_bias=False,
                         name="conv")(x, out_affine=affine)

  class Reference(nn.Module):
    @nn.compact
    def __call__(self, x):
      x = nn.Conv(5, (3, 3), padding=((1, 1), (1, 1)), use_bias=False,
                  name="conv")(x)
      return nn.BatchNorm(use_running_average=True, epsilon=1e-3,
                          name="bn")(x)

  rng = np.random.default_rng(5)
  x = jnp.asarray(rng.normal(size=(2, 9, 9, 3)), jnp.float32)
  variables = Folded().init(jax.random.key(0), x)
  ref_vars = Reference().init(jax.random.key(0), x)
  assert jax.tree.map(jnp.shape, variables) == jax.tree.map(jnp.shape,
                                                            ref_vars)
  # Statistics and affine away from the identity, so a wrong fold shows.
  variables = jax.tree.map(
      lambda v: jnp.asarray(rng.uniform(0.5, 1.5, v.shape), v.dtype),
      variables)

  def loss(params, module):
    y = module.apply({**variables, "params": params}, x)
    return jnp.sum(jnp.sin(y))

  for module in (Folded(), Reference()):
    np.testing.assert_allclose(
        np.asarray(module.apply(variables, x)),
        np.asarray(Reference().apply(variables, x)), rtol=1e-5, atol=1e-5)
  ours = jax.grad(loss)(variables["params"], Folded())
  ref = jax.grad(loss)(variables["params"], Reference())
  for path in (("conv", "kernel"), ("bn", "scale"), ("bn", "bias")):
    np.testing.assert_allclose(np.asarray(ours[path[0]][path[1]]),
                               np.asarray(ref[path[0]][path[1]]),
                               rtol=1e-4, atol=1e-5, err_msg="/".join(path))


@pytest.mark.parametrize("name,norm", [("caffenet", "none"),
                                       ("googlenet", "group"),
                                       ("googlenet", "none"),
                                       ("vgg16", "none"),
                                       ("efficientnet_lite0", "none")])
def test_plain_forms_compute_what_the_cpu_forms_do(name, norm):
  """A model built with the plain forms (layers.PLAIN, a GPU's: reduce_window
  pools, grouped convs, nn.relu, y + bias, no conditionals) gives the loss
  and every gradient of the same model built with XLA:CPU's (xla_cpu.OPS),
  and its lowered step has none of their conditionals."""
  variant = "lite" if name == "efficientnet_lite0" else "caffe"
  model = get_model_cls(name)(width=0.125, norm=norm, variant=variant)
  variables = xla_cpu.init_variables(model, (1, 56, 56, 3), 0)
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.normal(size=(2, 56, 56, 3)), jnp.float32)

  def loss(params, ops):
    pose, _ = model.clone(ops=ops).apply({**variables, "params": params}, x)
    return jnp.sum(jnp.square(pose - 1.0))

  step = lambda ops: jax.jit(jax.value_and_grad(lambda p: loss(p, ops)))
  conds = lambda ops: (lambda t: t.count("stablehlo.case") + t.count(
      "stablehlo.if"))(step(ops).lower(variables["params"]).as_text())
  tricks_loss, tricks_grad = step(xla_cpu.OPS)(variables["params"])
  assert conds(xla_cpu.OPS) > 0
  plain_loss, plain_grad = step(layers.PLAIN)(variables["params"])
  assert conds(layers.PLAIN) == 0
  np.testing.assert_allclose(float(plain_loss), float(tricks_loss), rtol=1e-5)
  for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(plain_grad),
                          jax.tree.leaves(tricks_grad)):
    scale = float(jnp.max(jnp.abs(b))) + 1e-12
    np.testing.assert_allclose(np.asarray(a) / scale, np.asarray(b) / scale,
                               atol=1e-4, err_msg=jax.tree_util.keystr(path))


def test_init_params_draws_what_the_modules_declare():
  """xla_cpu.init_variables (numpy, leaf by leaf) and model.init (the
  modules' own initializers, the plain backend's) give every leaf the same
  shape and scale."""
  model = get_model_cls("caffenet")(num_outputs=6, width=0.125, head_dim=64)
  shape = (1, 56, 56, 3)
  ours = xla_cpu.init_variables(model, shape, seed=0)
  theirs = model.init(jax.random.key(0), jnp.zeros(shape, jnp.float32))
  flat_ours = dict(jax.tree_util.tree_leaves_with_path(ours))
  flat_theirs = dict(jax.tree_util.tree_leaves_with_path(theirs))
  assert flat_ours.keys() == flat_theirs.keys()
  for path, a in flat_ours.items():
    b = flat_theirs[path]
    assert a.shape == b.shape, path
    sa, sb = float(np.std(a)), float(np.std(b))
    if a.size >= 1000:  # enough draws for the spread to say the scale
      assert sa == pytest.approx(sb, rel=0.15), (jax.tree_util.keystr(path), sa, sb)
    else:
      assert (sa == 0) == (sb == 0), jax.tree_util.keystr(path)


def test_the_backend_is_chosen_by_platform_and_keeps_the_init(monkeypatch):
  """XLA:CPU's forms on the CPU, the plain ones elsewhere (and on the CPU
  with POSEJAX_PLAIN_XLA=1); both draw the same initial variables for a
  seed, so a GPU run starts from its CPU run's weights."""
  monkeypatch.delenv("POSEJAX_PLAIN_XLA", raising=False)
  assert backends.for_platform("cpu") is backends.XLA_CPU
  assert backends.for_platform("gpu") is backends.PLAIN
  assert backends.for_platform("tpu").ops is layers.PLAIN
  monkeypatch.setenv("POSEJAX_PLAIN_XLA", "1")
  assert backends.for_platform("cpu") is backends.PLAIN
  assert not backends.PLAIN.conditional_update
  model = get_model_cls("caffenet")(num_outputs=6, width=0.125, head_dim=64)
  init = lambda b: b.init_variables(model.clone(ops=b.ops), (1, 56, 56, 3), 3)
  for a, b in zip(jax.tree.leaves(init(backends.PLAIN)),
                  jax.tree.leaves(init(backends.XLA_CPU))):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
