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
  """Fields every experiment config shares, at a preset's sizes (gpu: the
  demo's recipe at the paper's sizes, full width and 224 px, on one
  accelerator, sized for scripts/accelerator_run.sh, docs/accelerator.md)."""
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
                # (a fine-tune after the synthesized photos). At N = 200 of
                # the demo's 1000 it left testA where it was, over 3 seeds
                # (docs/training.md, "Real-frame tail").
                real_tail_steps=0,
                # Max |tilt, pan, roll| (degrees) of the label-consistent
                # turn each train photo gets (input_pipeline.turned_crop);
                # 0 = the paper's plain centre crop.
                rotate_deg=(0.0, 0.0, 0.0),
                # > 0: the crop is resized to this side before the net (its
                # field of view kept, its pixels per degree scaled); 0 = the
                # crop as it is. An A/B of the input's angular resolution:
                # 84 and 160 px left GoogLePose†'s testA rotation at
                # 1.63 / 1.66 deg against 1.60 at the crop's 112 (3 seeds,
                # docs/training.md "Input resolution"), so 0 stays.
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
    # From scratch (docs/training.md, "Making it learn"): GroupNorm after
    # every conv; the loss on standardized residuals with yaw as (sin, cos)
    # (in metres and degrees with w = 1 the angles outweighed position ~50x,
    # and yaw's seam at +-180 sat in the middle of the walk's headings);
    # a warm-up and a cosine decay. The paper's form stays selectable:
    # --config.model.norm=none --config.loss.units=raw
    # --config.loss.rotation=euler --config.optim.decay=step
    # --config.model.rotation_anchors=0.
    c.model.norm = "group"
    c.loss.units, c.loss.rotation = "standardized", "yaw_sincos"
    # Roll's w stays 1. Weighted 3x (--config.loss.w=1,1,1,1,1,3), over 3
    # seeds GoogLePose-dagger's testA rotation went from 1.60 to 1.48 deg
    # and from 1.55 to 1.28 deg on two stadium preparations, but from 2.45
    # to 3.08 deg on the courtyard, whose walk looks around the whole
    # circle: yaw paid for roll there (docs/training.md, "Roll's weight").
    c.optim.decay, c.optim.warmup_steps = "cosine", {"tiny": 3, "demo": 30,
                                                      "gpu": 100}[preset]
    c.eval_every_steps = {"tiny": 20, "demo": 100, "gpu": 500}[preset]
    c.optim.name = "adam"
    # 3e-3 for the GoogLeNet family at demo: over 3 seeds on one scene
    # GoogLePose-dagger's testB rotation fell from 3.90 to 3.35 deg (ranges
    # apart) and PoseNet*'s testA from 1.17 m / 1.66 deg to 0.87 m /
    # 1.45 deg (medians; ranges overlap); 1e-2 lost position in both
    # (docs/training.md, "Learning rate"). The other families, tiny and gpu
    # keep 1e-3 (not measured).
    c.optim.base_lr = 3e-3 if preset == "demo" and model in (
        "googlenet", "posenet") else 1e-3
    c.optim.weight_decay = 0.0
    c.optim.lr_mults = ()
    c.optim.decay_epochs = 0.0
    # From scratch, unit-scale inputs keep He-initialized activations O(1)
    # (0-255 inputs made the first outputs ~20 std off); Caffe's ImageNet
    # models expect plain mean subtraction, which the paper preset keeps.
    c.data.std = (58.395, 57.12, 57.375)
    # CoordConv (each pixel's column and row beside the image before conv1)
    # for the GoogLeNet family: GoogLePose-dagger's testA rotation fell
    # from 2.00 to 1.76 deg at 1000 steps, beyond the seed spread, at no
    # measurable cost (docs/training.md, "CoordConv"). PoseNet* was measured
    # with it too and gained nothing (configs/posenet.py turns it off).
    c.model.coords = model in ("googlenet", "posenet")
    # Position as 64 anchor classes plus an offset (posejax.training.anchors)
    # for every model: with the sampler's photos spread over their grid
    # cells (sampler.position_jitter), GoogLePose-dagger's testA position
    # fell from 0.77 to 0.38 m over 3 seeds (ranges apart; rotation 1.58 to
    # 1.78 deg, within the spread), and PoseNet*'s from 1.27 to 1.14 m
    # (docs/training.md, "Position anchors").
    c.model.anchors = {"tiny": 8, "demo": 64, "gpu": 64}[preset]
    # The heading as 16 anchor classes plus an offset as well, for every
    # model (yaw's (sin, cos), PoseNet's quaternion): on the courtyard, whose
    # walk looks through the whole circle, GoogLePose-dagger's testA
    # rotation fell from 5.82 to 3.16 deg over 3 seeds (ranges apart) and
    # PoseNet*'s from 5.65 to 3.78 deg (two seeds); on the stadium 2.02 to
    # 1.70 deg, within the spread, with testB position 1.48 to 1.79 m
    # (docs/training.md, "Heading anchors").
    c.model.rotation_anchors = {"tiny": 4, "demo": 16, "gpu": 16}[preset]
    c.total_epochs = 0.0
    # demo: GoogLeNet at width 0.25, crop 112, GroupNorm took 213-238 s for
    # 1000 x 32 images on the 2-core CPU (docs/training.md); at 300 steps
    # GoogLePose-dagger was still at 2.3 m on testA, at 1000 0.75 m.
    # gpu: 3000 x 64 images, ~10 epochs of its 20k photos as the demo's
    # 1000 x 32 are of its 3k (docs/accelerator.md sizes it).
    c.total_steps = {"tiny": 30, "demo": 1000, "gpu": 3000}[preset]
  return c
