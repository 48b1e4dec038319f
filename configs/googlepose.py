"""GoogLePose: GoogLeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

Trained on synthesized photos (synth/<synth_name>, default the preset's
name); GoogLePose-dagger mixes in the real train frames: real_fraction=0.5
(half of each batch) or -1 (pooled, natural proportion).

Command:
  python -m posejax.train --config configs/googlepose.py:preset=demo,scene_dir=data/x \
      --workdir runs/googlepose
Result (demo preset, stadium demo scene, 2-core CPU, 2026-12-14,
experiments/results/table2.md): GoogLePose testA median 11.01 m / 133.23
deg, testB 12.04 m / 115.99 deg; GoogLePose-dagger testA 11.22 m / 18.54
deg, testB 12.00 m / 41.34 deg (make demo runs of it: 8.63 m / 28.61 deg
and 10.89 m / 71.45 deg). Under-trained at these CPU sizes, at the level of
the mean pose; 1,200 steps gave 6.45 m / 7.17 deg (docs/evaluation.md).
The tiny preset runs in CI.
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
