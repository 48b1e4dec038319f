"""The fields every experiment config shares, at each preset's sizes.

An experiment config (configs/<model>.py) starts from `base_config` and sets
what is its own; `python -m posejax.train --config configs/<model>.py:...`
loads it through posejax.configlib.
"""

import ml_collections

from posejax import configlib
from posejax import presets


def base_config(preset: str, scene_dir: str, synth_name: str,
                model: str) -> ml_collections.ConfigDict:
  """Fields every experiment config shares, at a preset's sizes, for the
  model named `model` (config.model.name; its own choices are its config's).

  gpu: the demo's recipe at the paper's sizes, full width and 224 px, on
  one accelerator, sized for scripts/accelerator_run.sh (docs/accelerator.md).
  """
  if preset not in presets.NAMES:
    raise configlib.ConfigError(f"preset {preset!r} is not known; use one of "
                                f"{', '.join(presets.NAMES)}")
  c = ml_collections.ConfigDict()
  c.preset = preset
  c.scene_dir = scene_dir
  c.synth_name = synth_name
  c.seed = 0
  c.init_from = ""  # npz from posejax.models.convert_torch
  # Added to XLA_FLAGS before jax starts (XLA's GPU backend ignores
  # xla_cpu flags). YNNPACK for dots and convolutions: on the 2-core CPU the
  # fp32 224 px step ran 1.1-2x faster for all three models once the pools
  # and frozen BN had their own gradients; and for reductions, which
  # otherwise become reduce-window loops that cannot fuse their producers
  # (the gradient norm's squares were written out: docs/performance.md).
  c.xla_flags = ("" if preset == "gpu" else
                 "--xla_cpu_experimental_ynn_fusion_type=dot,reduce")
  c.model = dict(name=model, width={"tiny": 0.125, "demo": 0.25,
                                     "gpu": 1.0, "paper": 1.0}[preset],
                 head_dim=2048, dropout=preset == "paper", variant="caffe",
                 norm="none", pool=1, coords=False,
                 # K > 0: position as K anchor classes plus an offset
                 # (posejax.training.anchors); 0 regresses it directly.
                 anchors=0,
                 # The same for the rotation's unitless part: yaw's
                 # (sin, cos), or PoseNet's quaternion.
                 rotation_anchors=0,
                 # Off in the paper preset: the paper regresses raw units.
                 normalize_targets=preset != "paper")
  c.loss = dict(name="euclidean", kind="squared", w=(1.0,) * 6,
                rotation="euler", units="raw",
                wrap_angles=True, beta=500.0, learn_weights=False,
                # Weight of each head's anchor cross-entropy (model.anchors).
                anchor_weight=1.0,
                init_s_x=0.0, init_s_q=-3.0, aux_weights={})
  # The paper's SGD settings; tiny/demo train from scratch in minutes on a
  # CPU, where those rates would barely move, so they use Adam.
  c.optim = dict(name="sgd", base_lr=1e-6, momentum=0.9, weight_decay=5e-4,
                 decay_epochs=30.0, decay_factor=0.2,
                 lr_mults=(("fc_new|fc_out", 10.0),), clip_norm=0.0,
                 decay="step", warmup_steps=0)
  c.data = dict(crop=presets.crop(preset),
                std=(1.0, 1.0, 1.0), real_fraction=0.0, photometric=0.0,
                # Train on every k-th real train frame only (capture order):
                # how much synthesis is worth when the walk is sparse.
                real_every=1,
                # > 0: the last N steps train on the real train frames only
                # (a fine-tune after the synthesized photos); 200 of the
                # demo's 1000 left testA where it was, over 3 seeds
                # (docs/training.md, "Real-frame tail").
                real_tail_steps=0,
                # Max |tilt, pan, roll| (degrees) of the label-consistent
                # turn each train photo gets (input_pipeline.turned_crop);
                # 0 = the paper's plain centre crop.
                rotate_deg=(0.0, 0.0, 0.0),
                # > 0: the crop is resized to this side before the net (its
                # field of view kept, its pixels per degree scaled); 0 = the
                # crop as it is: 84 and 160 px left GoogLePose†'s testA
                # rotation where the crop's 112 had it, over 3 seeds
                # (docs/training.md, "Input resolution").
                input_size=0,
                num_threads=8 if preset == "gpu" else 2)
  c.batch_size = {"tiny": 8, "demo": 32, "gpu": 64, "paper": 90}[preset]
  c.accum_steps = 1
  c.total_epochs = 300.0
  c.total_steps = 0  # > 0 overrides total_epochs
  c.log_every_steps = {"tiny": 5, "demo": 25, "gpu": 50,
                       "paper": 100}[preset]
  c.eval_every_steps = {"tiny": 20, "demo": 200, "gpu": 500,
                        "paper": 5000}[preset]
  c.checkpoint_every_steps = {"tiny": 10, "demo": 100, "gpu": 1000,
                              "paper": 2000}[preset]
  c.keep_checkpoints = 3
  # Stop when a logged train loss exceeds this many times the first logged
  # one (0: never): a blow-up that stays finite, as GoogLePose's at step 50
  # did (loss 8.5e3 -> 2.6e6), is a bug to see, not a result to report.
  c.max_loss_ratio = 10.0
  c.eval = dict(batch_size={"tiny": 16, "demo": 64, "gpu": 128,
                           "paper": 90}[preset],
                max_images={"tiny": 64, "demo": 500, "gpu": 0,
                            "paper": 0}[preset])
  if preset != "paper":
    # From scratch (docs/training.md, "Making the method learn"): GroupNorm
    # after every conv; the loss on standardized residuals with yaw as
    # (sin, cos) (in metres and degrees with w = 1 the angles outweighed
    # position ~50x, and yaw's seam at +-180 sat among the walk's headings);
    # Adam with a warm-up and a cosine decay. The paper's form stays
    # selectable: --config.model.norm=none --config.loss.units=raw
    # --config.loss.rotation=euler --config.optim.decay=step
    # --config.model.rotation_anchors=0.
    c.model.norm = "group"
    c.loss.units, c.loss.rotation = "standardized", "yaw_sincos"
    c.optim.name = "adam"
    c.optim.decay, c.optim.warmup_steps = "cosine", {"tiny": 3, "demo": 30,
                                                      "gpu": 100}[preset]
    c.eval_every_steps = {"tiny": 20, "demo": 100, "gpu": 500}[preset]
    # A model's config sets its own rate (configs/googlepose.py: 3e-3 at
    # demo, measured; 1e-3 elsewhere, not measured).
    c.optim.base_lr = 1e-3
    c.optim.weight_decay = 0.0
    c.optim.lr_mults = ()
    c.optim.decay_epochs = 0.0
    # From scratch, unit-scale inputs keep He-initialized activations O(1)
    # (0-255 inputs made the first outputs ~20 std off); Caffe's ImageNet
    # models expect plain mean subtraction, which the paper preset keeps.
    c.data.std = (58.395, 57.12, 57.375)
    # Position as 64 anchor classes plus an offset and the heading (yaw's
    # (sin, cos), or PoseNet's quaternion) as 16 (posejax.training.anchors):
    # with them GoogLePose-dagger's testA position fell from 0.77 to 0.38 m
    # on the stadium, and its rotation from 5.82 to 3.16 deg on the
    # courtyard, over 3 seeds each (docs/training.md, "Position anchors",
    # "Heading anchors").
    c.model.anchors = {"tiny": 8, "demo": 64, "gpu": 64}[preset]
    c.model.rotation_anchors = {"tiny": 4, "demo": 16, "gpu": 16}[preset]
    c.total_epochs = 0.0
    # demo: at 300 steps GoogLePose-dagger was still at 2.3 m on testA, at
    # 1000 0.75 m; gpu: 3000 x 64 images, as many epochs of its photos as
    # the demo's 1000 x 32 (docs/accelerator.md sizes it).
    c.total_steps = {"tiny": 30, "demo": 1000, "gpu": 3000}[preset]
  return c
