"""GoogLePose: GoogLeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

Trained on synthesized photos (synth/<synth_name>, default the preset's
name); GoogLePose-dagger mixes in the real train frames: real_fraction=0.5
(half of each batch) or -1 (pooled, natural proportion).

Command:
  python -m posejax.train --config configs/googlepose.py:preset=demo,scene_dir=data/x \
      --workdir runs/googlepose
Result (demo preset: GroupNorm, standardized residuals with yaw as
(sin, cos), warm-up + cosine, 1000 steps; make demo from a fresh clone at
f445929 on a 2-core AMD EPYC, 2026-12-17): GoogLePose-dagger testA median
0.52 m / 2.42 deg, testB 2.94 m / 6.37 deg, against PoseNet* 1.93 m /
1.63 deg. Over 3 seeds (experiments/results/table2.md) GoogLePose-dagger
1.00 m / 2.72 deg on testA, GoogLePose (synthesized only) 2.39 m / 5.38
deg on testA and 2.77 m / 6.17 deg on testB. The paper's form:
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
