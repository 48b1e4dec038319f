"""GoogLePose: GoogLeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

Trained on synthesized photos (synth/<synth_name>, default the preset's
name); GoogLePose-dagger mixes in the real train frames: real_fraction=0.5
(half of each batch) or -1 (pooled, natural proportion).

Command:
  python -m posejax.train --config configs/googlepose.py:preset=demo,scene_dir=data/x \
      --workdir runs/googlepose
Result (demo preset: GroupNorm, standardized residuals with yaw as
(sin, cos), warm-up + cosine, 1000 steps, photos within +-15 deg of the
capture's headings with its pitch and roll; make demo from a fresh clone
at 0ad4adc on a 2-core AMD EPYC, 2026-12-17): GoogLePose-dagger testA
median 0.77 m / 1.75 deg, testB 2.17 m / 5.68 deg, against PoseNet*
1.29 m / 2.02 deg. Over 3 seeds on Table 2's scene (docs/training.md)
GoogLePose-dagger 0.649 m / 1.64 deg on testA. With the photos of f445929
(experiments/results/table2.md) GoogLePose (synthesized only) gave 2.39 m
/ 5.38 deg on testA and 2.77 m / 6.17 deg on testB. The paper's form:
--config.model.norm=none --config.loss.units=raw --config.loss.rotation=euler
--config.optim.decay=step (at 300 steps on the old all-round synthesis:
11.4 m / 19.2 deg, docs/training.md). The paper's loss alone
(--config.loss.units=raw --config.loss.rotation=euler, the demo's recipe
otherwise) at its best w, --config.loss.w=1,1,1,0.1,0.1,0.1:
GoogLePose-dagger testA 0.654 m / 2.93 deg against the default's 0.523 m /
2.42 deg on the same scene and seed (docs/training.md). The tiny preset
runs in CI.
"""

from posejax import configlib, train


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", synth_name="",
                          real_fraction=0.0)
  c = train.base_config(a.preset, a.scene_dir, a.synth_name or a.preset,
                        "googlenet")
  c.data.real_fraction = a.real_fraction
  c.loss.aux_weights = {"aux1": 0.3, "aux2": 0.3}
  if a.preset == "paper":
    c.optim.base_lr, c.optim.decay_factor = 1e-6, 0.2
  return c
